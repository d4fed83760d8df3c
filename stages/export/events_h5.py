"""`events.h5` of the released layout (REFERENCE_PIPELINE section 1.4.1): per event camera side, its CD events on
the main clock.

`ev/<side>/x`, `y` uint16 px, `p` uint8 (1 = ON), `t` uint64 µs on the main clock, 1-D, chunks of `chunk_rows`,
Blosc2 zstd 5 (bit-shuffle for x, y, p; byte-shuffle for t); `ms_to_idx` uint64 uncompressed, `ms_to_idx[k]` the
index of the first event at or after k ms (k = 0 .. t_last // 1000); `intrinsics` (3, 3) f64, `dist_coeffs` (4,)
f64 radtan [k1, k2, p1, p2], `resolution` int32 [W, H] of the raw sensor.

Where ours differs from the reference (the attrs of `ev/<side>` say so): `t` is our int64 main-clock ns floor-divided
to µs (the reference truncates float64 seconds x 1e6, which loses µs beyond ~2.5 h); events before main second 0
cannot be stored unsigned and are dropped and counted (the reference drops whole packets that start before it);
events past the clock's extrapolation bound were already left out by clock sync (its manifest counts them).
Written in the stream's batches: memory is one batch plus the open chunks.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import h5py
import hdf5plugin
import numpy as np

from pipeline.camera_geometry import intrinsics
from pipeline.errors import OctoError
from schemas.rig import CameraModel
from stages.clock_sync.api import iter_events_on_main

US_PER_MS = 1000


@dataclass
class EventCounts:
    """What one side's export wrote and dropped."""

    written: int = 0
    before_main_zero: int = 0


def _blosc(shuffle: int) -> dict[str, object]:
    return dict(hdf5plugin.Blosc2(cname="zstd", clevel=5, filters=shuffle))


def _append(ds: h5py.Dataset, values: np.ndarray) -> None:
    n = ds.shape[0]
    ds.resize((n + values.size,))
    ds[n:] = values


def calibration(group: h5py.Group, camera: CameraModel) -> None:
    """`intrinsics`, `dist_coeffs` (radtan 4) and `resolution` of a raw camera into `group` (k3 in an attr)."""
    group["intrinsics"] = intrinsics(camera)
    group["dist_coeffs"] = np.asarray(camera.distortion[:4], np.float64)
    group["resolution"] = np.array([camera.width, camera.height], np.int32)
    group.attrs["dist_k3"] = float(camera.distortion[4]) if len(camera.distortion) > 4 else 0.0


def write_side(group: h5py.Group, decoded: Path, synced: Path, sensor: str, camera: CameraModel,
               chunk_rows: int) -> EventCounts:
    """Every CD event of `sensor` into `group` (module docstring); an OctoError when times run backwards."""
    counts = EventCounts()
    datasets = {
        "x": group.create_dataset("x", (0,), np.uint16, maxshape=(None,), chunks=(chunk_rows,),
                                  **_blosc(hdf5plugin.Blosc2.BITSHUFFLE)),
        "y": group.create_dataset("y", (0,), np.uint16, maxshape=(None,), chunks=(chunk_rows,),
                                  **_blosc(hdf5plugin.Blosc2.BITSHUFFLE)),
        "t": group.create_dataset("t", (0,), np.uint64, maxshape=(None,), chunks=(chunk_rows,),
                                  **_blosc(hdf5plugin.Blosc2.SHUFFLE)),
        "p": group.create_dataset("p", (0,), np.uint8, maxshape=(None,), chunks=(chunk_rows,),
                                  **_blosc(hdf5plugin.Blosc2.BITSHUFFLE)),
    }
    ms_to_idx: list[np.ndarray] = []
    next_ms = 0  # the first ms whose index is not yet known
    last_t_us = -1
    for batch in iter_events_on_main(decoded, synced, sensor):
        t_ns = batch.column("t_ns").to_numpy()
        keep = t_ns >= 0
        counts.before_main_zero += int(np.count_nonzero(~keep))
        t_us = t_ns[keep] // 1000
        if t_us.size == 0:
            continue
        if t_us[0] < last_t_us or np.any(np.diff(t_us) < 0):
            raise OctoError(f"{synced}: {sensor}'s events run backwards on the main clock near {t_us[0]} µs; "
                            "rerun `octo clock-sync` (a clock fit that is not monotonic)")
        last_ms = int(t_us[-1]) // US_PER_MS
        if last_ms >= next_ms:  # first index at or after each new ms boundary
            bounds = np.arange(next_ms, last_ms + 1, dtype=np.int64) * US_PER_MS
            ms_to_idx.append(counts.written + np.searchsorted(t_us, bounds, side="left").astype(np.uint64))
            next_ms = last_ms + 1
        for name, column in (("x", "x"), ("y", "y"), ("p", "p")):
            _append(datasets[name], batch.column(column).to_numpy()[keep])
        _append(datasets["t"], t_us.astype(np.uint64))
        counts.written += int(t_us.size)
        last_t_us = int(t_us[-1])
    group.create_dataset("ms_to_idx", data=np.concatenate(ms_to_idx) if ms_to_idx else np.zeros(0, np.uint64))
    calibration(group, camera)
    group.attrs["sensor"] = sensor
    group.attrs["t_note"] = ("octo: main-clock int64 ns floor-divided to µs (the reference truncates float64 s x 1e6); "
                             "events before main second 0 dropped")
    group.attrs["dropped_before_main_zero"] = counts.before_main_zero
    return counts
