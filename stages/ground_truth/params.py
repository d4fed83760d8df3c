"""Parameters of the ground-truth stage (`params.yaml: ground_truth`), loaded strictly into a frozen dataclass.

Light on purpose: the stage declaration (`stages.ground_truth`) imports this module for the CLI.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from pipeline.errors import ConfigError

MethodName = Literal["ours", "reference"]
SampleRule = Literal["lidar", "every_frame"]
RectifyName = Literal["auto", "stereo", "undistort"]


@dataclass(frozen=True)
class GroundTruthParams:
    """Every tunable of the ground-truth stage.

    Sensors: lidar ("" = the rig's only `ouster_lidar`); rgb_camera ("" = the rig's left `flir_camera`);
        event_cameras (True: also label every event camera); rectify: the RGB / event rectified cameras
        (`pipeline.camera_geometry`: auto = stereo for a left/right pair, else undistort).
    Samples (`samples`): sample "lidar" (default: per LiDAR scan the left RGB frame nearest its reference time,
        as the paper pairs them) or "every_frame"; max_pair_gap_ms: a scan farther than this from every frame
        gets no sample. Depth and flow are defined at the frame's own mid-exposure time.
    Accumulation (`accumulate`): window_scans (scans each side of the sample); max_travel_m (a scan whose body
        position is farther than this from the body at the sample time is left out: LiDAR odometry's relative
        rotation error grows with travel, 0.14 deg per 10 m on the seed-11 mini sequence, and moves far points
        by pixels; 12 m halves the outliers of 25 m there for 2.4 points less coverage); min_depth_m, max_depth_m
        (z in the rectified camera); voxel_filter with voxel_m / voxel_min_scans (the reference's
        map-consistency filter: keep points whose voxel holds points of at least that many distinct scans).
    Dynamic points (`dynamic`): free-space carving in each neighbour scan's range image: a point is dynamic when
        at least dynamic_min_votes of the scans within dynamic_window_scans (every dynamic_voter_stride-th) saw
        through it by more than
        dynamic_margin_m + dynamic_margin_rel * range; the image mask is the projection of the dynamic points of
        the scans within mask_window_scans of the sample, dilated by mask_dilate_deg; mask_dir (optional) holds
        extra per-frame masks (`masks.NpzMaskSource`).
    Projection (`project`): the see-through test's neighbourhood spans visibility_radius_m at the pixel's depth,
        at most visibility_radius_deg (both as angles through the camera's focal length: the same scene
        neighbourhood in every camera); visibility_rel (a neighbour is "in front" when nearer by this share of
        the depth); surface_band_rel (points within this share behind the nearest one are averaged into the
        pixel's depth); fill_holes (one-pixel holes surrounded by one surface get their neighbours' mean);
        edge_rel (the outer ring of a near object, pixels with a 4-neighbour farther by more than this share of
        their depth, is left without depth: its centre often sees the background).
    Flow (`flow`): flow_gap_frames (the later frame is this many camera frames on: 20 = 0.2 s at 100 Hz, the
        reference's 2 scans).
    Method: "ours" or "reference" (REFERENCE_PIPELINE 4: +-reference_window scans at scan time, voxel filter,
        min-Z, truncation, nearest-frame pairing, flow over reference_flow_gap_scans); compare_reference: also
        score the reference method on the truth frames (simulated sequences) for the report.
    Outputs: frames_per_chunk (frames per NPZ shard); figure (QA figures); max_eval_frames (0 = all truth
        frames are scored).
    """

    lidar: str = ""
    rgb_camera: str = ""
    event_cameras: bool = True
    rectify: RectifyName = "auto"
    sample: SampleRule = "lidar"
    max_pair_gap_ms: float = 50.0
    window_scans: int = 30
    max_travel_m: float = 12.0
    min_depth_m: float = 0.5
    max_depth_m: float = 100.0
    voxel_filter: bool = False
    voxel_m: float = 0.3
    voxel_min_scans: int = 4
    dynamic_window_scans: int = 10
    dynamic_voter_stride: int = 1
    dynamic_min_votes: int = 2
    dynamic_margin_m: float = 0.3
    dynamic_margin_rel: float = 0.02
    mask_window_scans: int = 1
    mask_dilate_deg: float = 1.0
    mask_dir: str = ""
    visibility_radius_deg: float = 0.7
    visibility_radius_m: float = 0.12
    visibility_rel: float = 0.08
    surface_band_rel: float = 0.03
    fill_holes: bool = True
    edge_rel: float = 0.1
    flow_gap_frames: int = 20
    method: MethodName = "ours"
    compare_reference: bool = True
    reference_window: int = 30
    reference_flow_gap_scans: int = 2
    frames_per_chunk: int = 32
    figure: bool = True
    max_eval_frames: int = 0


def check_params(p: GroundTruthParams) -> None:
    """Refuse values that cannot work (ConfigError naming the key and the fix)."""
    where = "params.yaml: ground_truth"
    if not 0.0 < p.min_depth_m < p.max_depth_m:
        raise ConfigError(f"{where}: need 0 < min_depth_m < max_depth_m, got {p.min_depth_m}, {p.max_depth_m}")
    for key in ("window_scans", "dynamic_window_scans", "mask_window_scans", "reference_window"):
        if getattr(p, key) < 0:
            raise ConfigError(f"{where}: {key} must be >= 0, got {getattr(p, key)}")
    for key in ("flow_gap_frames", "reference_flow_gap_scans", "frames_per_chunk", "voxel_min_scans",
                "dynamic_min_votes", "dynamic_voter_stride"):
        if getattr(p, key) < 1:
            raise ConfigError(f"{where}: {key} must be >= 1, got {getattr(p, key)}")
    for key in ("max_travel_m", "voxel_m", "max_pair_gap_ms", "visibility_radius_m"):
        if getattr(p, key) <= 0:
            raise ConfigError(f"{where}: {key} must be > 0, got {getattr(p, key)}")
    if not 0.0 < p.visibility_rel < 1.0 or not 0.0 <= p.surface_band_rel < 1.0:
        raise ConfigError(f"{where}: visibility_rel must lie in (0, 1) and surface_band_rel in [0, 1)")
