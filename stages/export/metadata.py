"""The sequence's `metadata.jsonl` record (REFERENCE_PIPELINE section 0.2: the released index has one record per
sequence; the code that wrote it is not public, so each field's rule here is ours and stated):

- `bag_id`: the sequence directory's name; `session`: the rig bundle's name;
- `duration_s`: main-clock span of the LiDAR scans (first to last scan time);
- `sensor_dropout`: a synced sensor failed (clock_sync error entry) or the left camera has frames without a main
  time; `dropouts`: which;
- `distance_m`: path length of our trajectory; `mean_speed_mph`: distance over the trajectory's span;
  `idle_fraction`: share of trajectory knots slower than `IDLE_SPEED_MPS`;
- `gps_lat_min` / `_max`, `gps_lon_min` / `_max`: over the fixes with status >= 0 (null without GPS);
- `is_daytime`: null (no light sensor in the recording; a simulated sequence is daytime, said in `octo_note`);
- `has_seg`: false (no semantic labels are exported).
"""

from __future__ import annotations

from typing import Any

import numpy as np

IDLE_SPEED_MPS = 0.5
MPH_PER_MPS = 2.2369362921


def trajectory_summary(t_ns: np.ndarray, world_T_body: np.ndarray, speed_mps: np.ndarray) -> dict[str, float]:
    """distance_m, mean_speed_mph, idle_fraction of a trajectory (knots (N,), (N, 4, 4), body speeds (N,))."""
    steps = np.linalg.norm(np.diff(world_T_body[:, :3, 3], axis=0), axis=1)
    distance = float(steps.sum())
    span_s = float(t_ns[-1] - t_ns[0]) / 1e9 if t_ns.size > 1 else 0.0
    return {"distance_m": distance, "mean_speed_mph": distance / span_s * MPH_PER_MPS if span_s else 0.0,
            "idle_fraction": float(np.mean(speed_mps < IDLE_SPEED_MPS)) if speed_mps.size else 0.0}


def gps_bounds(data: np.ndarray | None) -> dict[str, float | None]:
    """Lat/lon bounds (deg) of `gps/data` rows (N, 7) with a fix (status >= 0); None without."""
    names = ("gps_lat_min", "gps_lat_max", "gps_lon_min", "gps_lon_max")
    if data is None or not np.any(data[:, 6] >= 0):
        return dict.fromkeys(names)
    fix = data[data[:, 6] >= 0]
    return dict(zip(names, (float(fix[:, 0].min()), float(fix[:, 0].max()), float(fix[:, 1].min()),
                            float(fix[:, 1].max())), strict=True))


def record(bag_id: str, session: str, duration_s: float, dropouts: list[str], trajectory: dict[str, float],
           gps: dict[str, float | None], simulated: bool) -> dict[str, Any]:
    """The metadata.jsonl record (module docstring)."""
    return {"bag_id": bag_id, "session": session, "duration_s": duration_s, "sensor_dropout": bool(dropouts),
            "dropouts": dropouts, **trajectory, **gps, "is_daytime": None, "has_seg": False,
            "octo_note": "simulated daytime sequence" if simulated else "is_daytime unknown (no light sensor)"}
