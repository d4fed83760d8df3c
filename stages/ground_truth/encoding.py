"""Storage encodings of depth and flow (the reference's, so its readers keep working; rounding, not truncation).

- depth: uint16 centimetres, ``round(z_m * 100)`` clipped to 1..65535, 0 = no depth;
- flow: int16 ``round(flow_px * FLOW_SCALE)`` per channel, both channels FLOW_INVALID (-32768) where the flow is
  unknown or out of range (|flow| > 4095.875 px).
"""

from __future__ import annotations

import numpy as np

DEPTH_SCALE_PER_M = 100.0
FLOW_SCALE = 8.0
FLOW_INVALID = -32768


def encode_depth_cm(depth_m: np.ndarray) -> np.ndarray:
    """(H,W) float metres (inf/nan = none) -> (H,W) uint16 cm, 0 = none."""
    d = np.asarray(depth_m, np.float64)
    ok = np.isfinite(d) & (d > 0)
    cm = np.clip(np.rint(np.where(ok, d, 0.0) * DEPTH_SCALE_PER_M), 1, 65535)
    return np.where(ok, cm, 0).astype(np.uint16)


def decode_depth_m(depth_cm: np.ndarray) -> np.ndarray:
    """uint16 cm -> float32 metres, NaN where 0."""
    d = np.asarray(depth_cm).astype(np.float32) / np.float32(DEPTH_SCALE_PER_M)
    return np.where(np.asarray(depth_cm) == 0, np.float32(np.nan), d)


def encode_flow(flow_px: np.ndarray) -> np.ndarray:
    """(H,W,2) float px (nan = none) -> (H,W,2) int16, FLOW_INVALID in both channels where invalid."""
    f = np.asarray(flow_px, np.float64)
    scaled = np.rint(np.where(np.isfinite(f), f, 0.0) * FLOW_SCALE)
    ok = np.asarray(np.isfinite(f).all(axis=-1) & (np.abs(scaled) <= 32767).all(axis=-1))
    out = np.where(ok[..., None], scaled, FLOW_INVALID)
    return out.astype(np.int16)


def decode_flow(flow_i16: np.ndarray) -> np.ndarray:
    """(H,W,2) int16 -> float32 px, NaN where invalid."""
    f = np.asarray(flow_i16)
    bad = (f == FLOW_INVALID).any(axis=-1)
    out = f.astype(np.float32) / np.float32(FLOW_SCALE)
    out[bad] = np.nan
    return out
