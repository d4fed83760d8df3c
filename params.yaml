# One section per stage (the registry in app/registry.py; each section is loaded strictly into the stage's
# frozen params dataclass: an unknown key is an error naming it). A key left out takes the dataclass default;
# every tunable is listed, with its unit and meaning, in the stage's params module.

# Sequences the per-sequence stages run over (data/<name>/raw holds each recording: bag/ + rig/).
sequences: &sequences
  - mini

# Simulated sequences (stages/simulate/params.py: SimulateParams): `octo simulate` writes data/<name>/raw.
simulate:
  mini:
    preset: mini
    seed: 0
    duration_s: 15.0
    faults: ""

# Decode (stages/decode/params.py: DecodeParams).
decode:
  strict: false
  reorder_window_ns: 500000000
  default_video_rate_hz: 100
  lidar_compress_npz: false

# Clock sync (stages/clock_sync/config.py: ClockSyncParams); Kalman noise per sensor comes from each rig.yaml.
clock_sync:
  strict: false
  max_extrapolation_s: 10.0
  gate_sigma: 5.0
  gate_after: 30
  min_pulses: 10
  event_strategy: on_read
  qa_figures: true

# Odometry (stages/odometry/params.py: OdometryParams): a backend's first pass, then offline refinement: the
# trajectory fused with the IMU (gyro + accelerometer, biases and gravity estimated), then `refine_passes` times
# local-map registration with per-point deskew and the fusion again (without an IMU: white-jerk smoothing).
odometry:
  backend: kiss_icp
  min_range_m: 1.0
  max_range_m: 100.0
  voxel_size_m: 1.0
  refine_passes: 2
  imu_fusion: true
  smooth: true

# Ground truth (stages/ground_truth/params.py: GroundTruthParams): per LiDAR scan the nearest left RGB frame,
# labelled at its mid-exposure time in the rectified RGB and event cameras: +-30 scans within 12 m of travel,
# moving points removed by free-space carving, see-through test, depth uint16 cm, flow int16 x 8 over 20 frames
# (0.2 s); the reference method is scored beside ours on simulated sequences.
ground_truth:
  sample: lidar
  window_scans: 30
  max_travel_m: 12.0
  dynamic_window_scans: 10
  flow_gap_frames: 20
  method: ours
  compare_reference: true

# Event filter bank (stages/events/params.py: EventsParams; the paper's appendix values): denoise, leaky
# integrators, gamma, normalisation, read out at the left RGB frame paired with each LiDAR scan.
events:
  denoise: true
  denoise_window_px: 3
  denoise_window_ns: 1000000
  tau_ms: [8.0, 18.0, 44.0]
  alpha: [0.0247, 0.01105, 0.00454]
  gamma: [0.4, 0.5, 0.6]
  norm: [0.5289, 0.3912, 0.2587]
  readout: lidar
  qa_figures: true

# Windows (stages/windows/params.py: WindowsParams; the paper's sample definition): 8 LiDAR scans 0.2 s apart
# (1.4 s), the left RGB frame and event readout paired with each, 1.6 s of IMU at 400 Hz; training windows every
# 0.4 s, val/test windows without overlap; 3 s time blocks cycling train, train, val, test.
windows:
  frames: 8
  frame_spacing_s: 0.2
  imu_window_s: 1.6
  train_stride_s: 0.4
  eval_stride_s: 1.4
  min_speed_mps: 1.0
  split_block_s: 3.0
  split_cycle: [train, train, val, test]
  image_px: 192
  lidar_fov_deg: 90.0

# Report (stages/report/params.py: ReportParams): one HTML page per sequence, data/<name>/report/report.html.
report:
  embed_max_mb: 20.0

# Tokenizer training (stages/train_tokenizer/params.py: TrainTokenizerParams; architectures in models/presets.py):
# one FSQ tokenizer per modality on the windows of `sequences` (the same list as above), scored on the held-out
# (val, test) windows. `tiny` trains on 2 CPU cores in about a minute per modality; `paper` is the paper's table
# (run it with torchrun on GPUs).
train_tokenizer:
  modalities: [rgb, events, lidar, imu]
  sequences: *sequences
  preset: tiny
  steps: 300
  num_workers: 0
  checkpoint_every: 100

# Token targets (stages/tokens/params.py: TokensParams): per sequence, the frozen tokenizers of data/tokenizers
# applied to every window (FSQ values and code indices per token): the masked autoencoder's targets.
tokens:
  modalities: [rgb, events, lidar, imu]
  threads: 0

# MAE pretraining (stages/train_mae/params.py: TrainMaeParams; architectures in models/mae_presets.py): one model
# per variant (late fusion, early fusion, RGB-only image and video MAEs) on the windows and token targets of
# `sequences`; scored on `held_out_sequences` (split by sequence) or, with none, on the val/test windows of
# `sequences` (the mini sequence alone: split by time). `tiny` trains on CPU; `paper` is the paper's table. On mini
# (`make run`) only the late-fusion model: mini's 11 training windows teach a model nothing a comparison could use
# (the training sets below train all four).
train_mae:
  variants: [late]
  sequences: *sequences
  held_out_sequences: []
  preset: tiny
  steps: 200
  num_workers: 0
  checkpoint_every: 100

# Release export (stages/export/params.py: ExportParams): every sequence in the published OctoSense layout
# (data/<sequence>/release: data.h5, events.h5, rgb_left_rect_depth.h5, flow.h5, img_<side>.mp4, metadata.jsonl),
# checked against schemas/release_schema.yaml.
export:
  events_chunk_rows: 500000

# Streaming embeddings (stages/embed/params.py: EmbedParams): every sequence streamed step by step (0.2 s) through
# the late-fusion MAE (data/mae/late, so `late` must stay in train_mae.variants; `octo embed --checkpoint` takes
# any other train_mae output), its per-step representation and latency in data/<sequence>/embeddings.
embed:
  steps_per_shard: 256
  threads: 1  # pinned: the encoder's last bits depend on the thread count (stages/embed/params.py)
  device: auto

# Training sets (pipeline/training_sets.py): simulated multi-sequence projects beside the mini one, split by
# sequence. `octo dvc-yaml` writes sets/<name>/{params.yaml,dvc.yaml} from this file; `cd sets/<name> && dvc repro`
# builds one into sets/<name>/data (`make run` stays on mini). Sequence names: <set>_s<seed>.
sets:
  sim60:
    preset: mini
    duration_s: 60.0
    seeds: [101, 102, 103, 104]
    held_out_seeds: [105, 106]
    mae_variants: [late, early, rgb_image, rgb_video]
