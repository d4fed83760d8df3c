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
