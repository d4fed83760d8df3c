"""Per-sensor entries of `clock_report.json`: what was used, what was rejected and why, how good the fit is.

An entry (`sensor_entry`) has: `status` ("ok"), the sync `kind`, the Kalman `clock_filter` (r_std_s, q_diag),
`pulses_detected` (pulses/edges the extraction found), `pulses_assigned` (given a main second),
`pulses_used` (assigned and accepted by the Kalman gate), `rejected` (count per reason: the coded-PPS
statuses `bad_code`, `off_grid`, `duplicate`, `unanchored`, `conflict`, `code_mismatch`, and `kalman_gate`),
`rejected_total`, `code_edges` (second edges of split pulses: part of a code, not a rejection),
`missed_seconds` (seconds inside the assigned span without a pulse) and their count, the first/last
assigned second, `drift_ppm` (device minus main rate over the span), skew range (ppm), `innovation_rms_ns`
(forward pass, used pulses), `residual_rms_ns` / `residual_max_abs_ns` (pulse main time minus the smoothed
map), the extraction facts (`extraction`), the QA figure, and with simulator truth the clock's `accuracy`
(`accuracy.clock_accuracy`; for the Ouster also `accuracy.pre_lock`, the measured error of its pre-lock column
times). The Ouster's entry also has `pre_lock` (`lidar_sync`): how its columns recorded before the sync-pulse
lock were mapped (the jump at the lock, the oscillator rate, the grid residual), their counts, and the estimated
error (`estimated_error_rms_us`, `estimated_error_max_us`), or `error` when they could not be mapped. A sensor
that could not be synced has
`status` "error" and `error` (what failed and how to fix it) instead.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from schemas.rig import ClockFilterParams
from schemas.units import NS_PER_S
from stages.clock_sync import coded_pps
from stages.clock_sync.kalman import ClockFit
from stages.clock_sync.pulse_sources import SensorPulses

NOT_REJECTIONS = (coded_pps.OK, coded_pps.CODE_EDGE)


def filter_entry(params: ClockFilterParams) -> dict[str, Any]:
    """The Kalman noise as written in rig.yaml: measurement std (s) and per-second process variances."""
    return {"r_std_s": float(params.r_std_s), "q_diag": [float(q) for q in params.q_diag]}


def sensor_entry(kind: str, params: ClockFilterParams, pulses: SensorPulses, fit: ClockFit) -> dict[str, Any]:
    """Report entry of a synced sensor (see the module doc)."""
    qa = fit.qa()
    dec = pulses.decode
    rejected: dict[str, int] = {}
    if dec is not None:
        counts = dec.counts()
        for status, name in coded_pps.STATUS_NAMES.items():
            if status not in NOT_REJECTIONS and counts[name]:
                rejected[name] = counts[name]
        missed = dec.missed_seconds()
        detected = int(dec.t_dev_ns.size)
        code_edges = counts["code_edge"]
    else:
        sec = np.floor_divide(fit.t_ns, NS_PER_S)
        missed = np.setdiff1d(np.arange(sec[0], sec[-1] + 1), sec)
        detected = int(fit.t_ns.size)
        code_edges = 0
    n_gate = int(fit.rejected.sum())
    if n_gate:
        rejected["kalman_gate"] = n_gate
    return {
        "status": "ok",
        "kind": kind,
        "clock_filter": filter_entry(params),
        "pulses_detected": detected,
        "pulses_assigned": int(fit.t_ns.size),
        "pulses_used": int(fit.t_ns.size - n_gate),
        "rejected": rejected,
        "rejected_total": int(sum(rejected.values())),
        "kalman_gate_rejected_seconds": (np.floor_divide(fit.t_ns[fit.rejected], NS_PER_S)).tolist(),
        "code_edges": int(code_edges),
        "missed_seconds": missed.tolist(),
        "n_missed_seconds": int(missed.size),
        "seconds": [int(fit.t_ns[0] // NS_PER_S), int(fit.t_ns[-1] // NS_PER_S)],
        "drift_ppm": qa["drift_ppm"],
        "skew_ppm": [qa["skew_ppm_min"], qa["skew_ppm_max"]],
        "innovation_rms_ns": qa["innovation_rms_ns"],
        "residual_rms_ns": qa["residual_rms_ns"],
        "residual_max_abs_ns": qa["residual_max_abs_ns"],
        "extraction": pulses.info,
    }


def error_entry(kind: str, message: str) -> dict[str, Any]:
    """Report entry of a sensor that could not be synced."""
    return {"status": "error", "kind": kind, "error": message}
