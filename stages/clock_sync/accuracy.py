"""Accuracy of the fitted clocks against the simulator's truth (the stage's optional `truth` input).

For each fitted clock, main times every `step_ns` over the recording are taken to the device clock through the
true clock map (`stages.simulate.api`), mapped back with the fitted `MainClock` (what every stream of the sensor
goes through), and compared: error = fitted main time - true main time. Samples the fit does not map (beyond the
extrapolation bound) are counted, not scored. The Ouster is scored on its pulse-locked timestamp clock from the
lock on (`ouster_timestamp_clock`), as the clock fit maps post-lock timestamps; its pre-lock column times (mapped
through the column grid across the lock, `lidar_sync`) are scored against the oscillator's truth map
(`prelock_accuracy`).

An entry (`clock_accuracy`): `rms_us`, `max_abs_us` over every mapped sample; `in_span_rms_us`,
`in_span_max_abs_us` over the samples inside the pulse span (interpolated, not extrapolated); `samples`,
`extrapolated_samples`, `unmapped_samples`, `step_ns`, and the main-time span scored. `accuracy_qa` flattens
the entries for the manifest (`qa.accuracy`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from pipeline.shards import ShardSet
from stages.clock_sync.main_clock import MainClock
from stages.simulate.api import (
    OUSTER_OSCILLATOR,
    ouster_timestamp_clock,
    recording_span_ns,
    truth_clock,
    truth_clocks,
)

OUSTER_KIND = "ouster_sync_pulse_in"


def _rms_max_us(err_ns: np.ndarray) -> tuple[float | None, float | None]:
    if err_ns.size == 0:
        return None, None
    e = err_ns.astype(np.float64)
    return round(float(np.sqrt(np.mean(e**2))) / 1e3, 3), round(float(np.abs(e).max()) / 1e3, 3)


def clock_accuracy(clock: MainClock, sync_kind: str, truth: ShardSet, step_ns: int) -> dict[str, Any]:
    """Error of `clock` (a sensor's or the host's fit; `sync_kind` its rig sync kind) against the true clock."""
    t0, t1 = recording_span_ns(truth)
    if sync_kind == OUSTER_KIND:
        true_clock: Any = ouster_timestamp_clock(truth)
        t0 = max(t0, true_clock.lock_t_ns)
    elif clock.name in truth_clocks(truth):
        true_clock = truth_clock(truth, clock.name)
    else:
        return {"error": f"no truth clock for {clock.name!r} (truth has {truth_clocks(truth)})"}
    t_true = np.arange(-(-t0 // step_ns) * step_ns, t1, step_ns, dtype=np.int64)
    mapped = clock.map(true_clock.to_device(t_true))
    err = mapped.t_ns[mapped.ok] - t_true[mapped.ok]
    inside = ~mapped.extrapolated[mapped.ok]
    rms, worst = _rms_max_us(err)
    rms_in, worst_in = _rms_max_us(err[inside])
    return {"rms_us": rms, "max_abs_us": worst, "in_span_rms_us": rms_in, "in_span_max_abs_us": worst_in,
            "samples": int(err.size), "extrapolated_samples": int((~inside).sum()),
            "unmapped_samples": int((~mapped.ok).sum()), "step_ns": int(step_ns),
            "t_ns": [int(t_true[0]), int(t_true[-1])] if t_true.size else []}


def prelock_accuracy(columns: list[tuple[np.ndarray, np.ndarray]], truth: ShardSet) -> dict[str, Any]:
    """Error of the Ouster's pre-lock column times: (t_dev_ns, t_ns) pairs of the mapped pre-lock columns against
    the true main time of those free-running timestamps (the oscillator's truth map, `truth/clocks/lidar`)."""
    if not columns:
        return {"columns": 0, "rms_us": None, "max_abs_us": None}
    t_dev = np.concatenate([c[0] for c in columns])
    t_ns = np.concatenate([c[1] for c in columns])
    err = t_ns - truth_clock(truth, OUSTER_OSCILLATOR).to_main(t_dev)
    rms, worst = _rms_max_us(err)
    return {"columns": int(err.size), "rms_us": rms, "max_abs_us": worst,
            "mean_us": round(float(err.astype(np.float64).mean()) / 1e3, 3)}


def accuracy_qa(entries: dict[str, dict[str, Any]]) -> dict[str, float | None]:
    """The manifest's flat `qa.accuracy`: `<sensor> clock RMS error (us)` and `<sensor> clock max error (us)`;
    for the Ouster also `<sensor> pre-lock column time RMS error (us)` and `... max error (us)`."""
    out: dict[str, float | None] = {}
    for name, entry in sorted(entries.items()):
        if "error" in entry:
            continue
        out[f"{name} clock RMS error (us)"] = entry["rms_us"]
        out[f"{name} clock max error (us)"] = entry["max_abs_us"]
        pre = entry.get("pre_lock")
        if pre and pre.get("columns"):
            out[f"{name} pre-lock column time RMS error (us)"] = pre["rms_us"]
            out[f"{name} pre-lock column time max error (us)"] = pre["max_abs_us"]
    return out
