# Sequences the per-sequence stages run over (directories data/<name>/raw hold each recording: bag/ + rig/).
sequences:
  - mini

# Simulated sequences: `octo simulate` writes data/<name>/raw (bag/, rig/, truth/).
simulate:
  mini:
    preset: mini
    seed: 0
    duration_s: 15.0
    faults: ""

# Clock sync (stages/clock_sync/config.py: ClockSyncParams); Kalman noise per sensor comes from each rig.yaml.
clock_sync:
  max_extrapolation_s: 10.0
  gate_sigma: 5.0
  gate_after: 30
  min_pulses: 10
  event_strategy: on_read
  qa_figures: true
