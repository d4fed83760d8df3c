"""Scores against the simulator's truth: depth, flow, and the dynamic-point labels.

Depth (per camera and method, over the scored frames): median and mean absolute relative error |z - z*| / z* over
pixels with both depths, outlier rate (relative error > 5 %), coverage (pixels with depth, in the whole image
and in its lower half), and the outlier rate on truly dynamic pixels. Flow: end-point error against the truth
flow on static pixels (truth static, both valid): median, mean, and the shares above 1 px and 3 px. The truth flow
for any gap is the static-scene flow of the truth depth between the truth camera poses at the two frames' true
mid-exposure times (`flow.ego_flow`); for a gap of one frame it is also the simulator's own flow. Dynamic
points (per LiDAR pixel, over every labelled scan): the share of truly dynamic points removed and of truly static
points kept (DynamicMap benchmark's DA and SA).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

OUTLIER_REL = 0.05


@dataclass
class DepthScore:
    """Accumulates one camera's depth metrics for one method."""

    rel: list[np.ndarray] = field(default_factory=list)
    coverage: list[float] = field(default_factory=list)
    coverage_lower: list[float] = field(default_factory=list)
    dynamic_bad: int = 0
    dynamic_valid: int = 0

    def add(self, depth_m: np.ndarray, truth_m: np.ndarray, truth_dynamic: np.ndarray) -> None:
        """One frame: depth_m (H,W) NaN = none; truth_m (H,W) inf = none; truth_dynamic (H,W) bool."""
        est = np.isfinite(depth_m)
        both = est & np.isfinite(truth_m) & (truth_m > 0)
        rel = np.abs(depth_m[both] - truth_m[both]) / truth_m[both]
        self.rel.append(rel.astype(np.float32))
        h = depth_m.shape[0]
        self.coverage.append(float(est.mean()))
        self.coverage_lower.append(float(est[h // 2:].mean()))
        dyn = both & truth_dynamic
        self.dynamic_valid += int(dyn.sum())
        self.dynamic_bad += int((np.abs(depth_m[dyn] - truth_m[dyn]) > OUTLIER_REL * truth_m[dyn]).sum())

    def summary(self) -> dict[str, float]:
        """depth_* metrics (fractions, not %)."""
        rel = np.concatenate(self.rel) if self.rel else np.zeros(0, np.float32)
        if rel.size == 0:
            return {"frames": float(len(self.coverage)), "depth_pixels": 0.0}
        return {"frames": float(len(self.coverage)), "depth_pixels": float(rel.size),
                "depth_median_abs_rel": float(np.median(rel)), "depth_mean_abs_rel": float(rel.mean()),
                "depth_outlier_rate": float((rel > OUTLIER_REL).mean()),
                "coverage": float(np.mean(self.coverage)), "coverage_lower_half": float(np.mean(self.coverage_lower)),
                "dynamic_pixel_outlier_rate": self.dynamic_bad / max(self.dynamic_valid, 1)}


@dataclass
class FlowScore:
    """Accumulates one camera's flow end-point errors for one method and gap."""

    epe: list[np.ndarray] = field(default_factory=list)

    def add(self, flow_px: np.ndarray, truth_px: np.ndarray, static: np.ndarray) -> None:
        """One frame: flow_px / truth_px (H,W,2) NaN = none; static (H,W) bool truth-static pixels."""
        ok = static & np.isfinite(flow_px).all(-1) & np.isfinite(truth_px).all(-1)
        self.epe.append(np.linalg.norm(flow_px[ok] - truth_px[ok], axis=-1).astype(np.float32))

    def summary(self, prefix: str) -> dict[str, float]:
        """<prefix>_epe_median / _epe_mean (px), _outlier_1px / _outlier_3px (fractions), _pixels."""
        e = np.concatenate(self.epe) if self.epe else np.zeros(0, np.float32)
        if e.size == 0:
            return {f"{prefix}_pixels": 0.0}
        return {f"{prefix}_pixels": float(e.size), f"{prefix}_epe_median": float(np.median(e)),
                f"{prefix}_epe_mean": float(e.mean()), f"{prefix}_outlier_1px": float((e > 1.0).mean()),
                f"{prefix}_outlier_3px": float((e > 3.0).mean())}


@dataclass
class DynamicScore:
    """Dynamic-point labels against truth, over LiDAR pixels with a point."""

    dynamic_removed: int = 0
    dynamic_total: int = 0
    static_kept: int = 0
    static_total: int = 0
    scans: int = 0

    def add(self, predicted: np.ndarray, truth: np.ndarray) -> None:
        """predicted, truth (N,) bool per point (True = dynamic)."""
        self.dynamic_total += int(truth.sum())
        self.dynamic_removed += int((predicted & truth).sum())
        self.static_total += int((~truth).sum())
        self.static_kept += int((~predicted & ~truth).sum())
        self.scans += 1

    def summary(self) -> dict[str, float]:
        """dynamic_removed_rate (DA), static_kept_rate (SA), counts."""
        return {"scans": float(self.scans), "dynamic_points": float(self.dynamic_total),
                "static_points": float(self.static_total),
                "dynamic_removed_rate": self.dynamic_removed / max(self.dynamic_total, 1),
                "static_kept_rate": self.static_kept / max(self.static_total, 1)}


def flatten(report: dict[str, Any], prefix: str = "") -> dict[str, float]:
    """Nested report -> flat `a/b/c` -> number (the manifest's qa.accuracy)."""
    out: dict[str, float] = {}
    for k, v in report.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(flatten(v, key + "/"))
        elif isinstance(v, int | float):
            out[key] = float(v)
    return out
