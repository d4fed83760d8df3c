"""Parameters of the clock_sync stage (`params.yaml: clock_sync`), loaded strictly into frozen dataclasses.

Every tuning choice of clock sync is a field here, with today's values as defaults; facts of the Teensy protocol
(block length, codes, pulse widths, split-pulse offsets) are not: they come from the rig bundle (`rig.yaml: pps`,
`schemas.rig.PpsProtocol`), and `check_params` refuses tolerances that the protocol makes ambiguous. Kalman noise
per sensor comes from the rig bundle too (`sync.clock_filter`, `host_clock_filter`), else the paper's table
(`kalman.KF_DEFAULTS`).

This module imports no heavy library: the stage declaration (`stages.clock_sync`) imports it for the CLI.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from pipeline.errors import ConfigError
from schemas.rig import PpsProtocol
from schemas.units import NS_PER_MS, NS_PER_S


@dataclass(frozen=True)
class CodedPpsParams:
    """Tolerances of the coded-PPS decoder (`coded_pps`; its module docstring describes the algorithm).

    width_tol_ns: a wide pulse is code k when within this of the protocol's width for k (plain: the base width).
    interval_tol_ns: a split pair is code k when its rise interval is within this of the protocol's interval.
    grid_tol_ns: base tolerance of a pulse against the predicted 1 s grid slot (must exceed edge noise).
    max_skew_ppm: bound on the device rate error before a chain has a rate estimate.
    rate_tol_ppm: rate uncertainty once estimated (covers drift); gaps widen the tolerance by it.
    max_grid_tol_ns: a chain whose tolerance over the gap would exceed this takes no more pulses.
    stale_short_chain_ns: a chain of one or two pulses takes no pulse after a gap longer than this.
    rate_window: pulses (the chain's last ones) whose periods give the chain's robust rate (median).
    base_window: pulses (the chain's last ones) whose predictions give the chain's robust last slot (median).
    run_span_s: coded members of a chain at most this many seconds apart form one coded run.
    min_votes: agreeing codes needed to anchor a coded run (a full run has max_code or max_code + 1).
    realign_votes: agreeing codes a run needs to overrule a disagreeing run of the same chain.
    assume_first_block: without coarse times, the first segment is block 0 when it starts in the first coded run
        (the sensor was recording before START, as on the rig).
    """

    width_tol_ns: int = 2 * NS_PER_MS
    interval_tol_ns: int = 3 * NS_PER_MS
    grid_tol_ns: int = 2 * NS_PER_MS
    max_skew_ppm: float = 200.0
    rate_tol_ppm: float = 20.0
    max_grid_tol_ns: int = 300 * NS_PER_MS
    stale_short_chain_ns: int = 10 * NS_PER_S
    rate_window: int = 17
    base_window: int = 8
    run_span_s: int = 16
    min_votes: int = 3
    realign_votes: int = 5
    assume_first_block: bool = True


@dataclass(frozen=True)
class PulseParams:
    """Pulse extraction from the decoded streams (`pulses`).

    trigger_dup_window_us: an event-camera trigger edge repeating the previous edge's value within this is a
        duplicate report and dropped.
    max_leading_gap_ns: the trigger edge followed by a median gap shorter than this (to the next opposite edge)
        leads a pulse; it must lie between the protocol's widest pulse and its shortest low gap. None: half a
        second, the midpoint between them for any protocol (`leading_gap_ns`).
    imu_same_edge_tol_ns: VectorNav samples whose `timestartup - timesyncin` agree within this see one edge.
    host_edge_window_ns: VectorNav samples at most this long after an edge give its host (record) time.
    """

    trigger_dup_window_us: int = 1_000
    max_leading_gap_ns: int | None = None
    imu_same_edge_tol_ns: int = 100_000
    host_edge_window_ns: int = 100 * NS_PER_MS


@dataclass(frozen=True)
class ClockSyncParams:
    """clock_sync parameters.

    max_extrapolation_s: samples up to this far (s, device clock) outside a sensor's pulse span are mapped
        with the end state and flagged `extrapolated`; farther ones are dropped and counted.
    gate_sigma, gate_after: Kalman innovation gate (reject |y| / sqrt(S) > gate_sigma from pulse gate_after on).
    kalman_p0: initial state variances [offset s^2, skew] of every clock fit.
    min_pulses: a sensor with fewer assigned pulses is not synced (an error entry in report and manifest).
    event_strategy: "on_read" (CD events are mapped when read, `api.iter_events_on_main`) or "rewrite" (the
        stage writes `<event cam>/cd` with `t_ns`); both give identical times.
    qa_figures: write the per-sensor QA PNG.
    strict: exit 1 when a sensor cannot be synced (the others are synced either way).
    lidar_lock_jump_ns: a backward jump of the Ouster timestamps larger than this, landing on the lock second,
        is the sync-pulse lock (`lidar_sync`).
    lidar_prelock: map the LiDAR columns recorded before the Ouster locked to its sync pulse (free-running
        timestamps) through the column grid across the lock (`lidar_sync`); False leaves them unmapped (-1).
    lidar_prelock_rate_window_s: post-lock seconds whose columns give the main-time column period (the
        oscillator's rate) of the pre-lock map.
    lidar_prelock_max_grid_rms_ns: the columns across the lock must fit one regular grid to this residual RMS;
        otherwise the pre-lock columns stay unmapped (a warning says why).
    batch_rows: rows per batch when tables and CD events are mapped (bounds memory).
    accuracy_step_ns: with simulator truth, the accuracy of each clock is sampled every this many main ns.
    coded_pps, pulses: the decoder and pulse extraction tolerances (params.yaml sub-sections).
    """

    max_extrapolation_s: float = 10.0
    gate_sigma: float = 5.0
    gate_after: int = 30
    kalman_p0: tuple[float, float] = (1.0, 1e-6)
    min_pulses: int = 10
    event_strategy: Literal["on_read", "rewrite"] = "on_read"
    qa_figures: bool = True
    strict: bool = False
    lidar_lock_jump_ns: int = 500_000
    lidar_prelock: bool = True
    lidar_prelock_rate_window_s: float = 30.0
    lidar_prelock_max_grid_rms_ns: float = 5000.0
    batch_rows: int = 1 << 20
    accuracy_step_ns: int = 10 * NS_PER_MS
    coded_pps: CodedPpsParams = field(default_factory=CodedPpsParams)
    pulses: PulseParams = field(default_factory=PulseParams)

    @property
    def max_extrapolation_ns(self) -> int:
        """`max_extrapolation_s` as int64 ns."""
        return int(round(self.max_extrapolation_s * NS_PER_S))


def _widest_pulse_ns(protocol: PpsProtocol) -> int:
    wide = protocol.wide_base_ms + protocol.max_code * protocol.wide_step_ms
    return max(wide, protocol.base_pulse_ms) * NS_PER_MS


def leading_gap_ns(params: PulseParams) -> int:
    """The leading-edge gap threshold: `max_leading_gap_ns`, else half the 1 s PPS period. A pulse is at most the
    protocol's widest pulse (W) long and its low gap at least 1 s - W, so 0.5 s is the midpoint between the two
    for every protocol `check_params` accepts (W < 0.5 s)."""
    return params.max_leading_gap_ns if params.max_leading_gap_ns is not None else NS_PER_S // 2


def check_params(params: ClockSyncParams, protocol: PpsProtocol, where: str) -> None:
    """ConfigError (naming the field and the fix) for parameters that cannot work with `protocol`."""
    c, p = params.coded_pps, params.pulses
    step_ns = min(protocol.wide_step_ms, protocol.wide_base_ms - protocol.base_pulse_ms) * NS_PER_MS
    if not 0 <= 2 * c.width_tol_ns < step_ns:
        raise ConfigError(f"{where}: coded_pps.width_tol_ns={c.width_tol_ns} must be >= 0 and under half the "
                          f"protocol's width step ({step_ns} ns): two codes would overlap")
    if not 0 <= 2 * c.interval_tol_ns < protocol.split_rise_step_ms * NS_PER_MS:
        raise ConfigError(f"{where}: coded_pps.interval_tol_ns={c.interval_tol_ns} must be >= 0 and under half "
                          f"the protocol's split step ({protocol.split_rise_step_ms} ms): two codes would overlap")
    widest = _widest_pulse_ns(protocol)
    if not widest < leading_gap_ns(p) < NS_PER_S - widest:
        raise ConfigError(f"{where}: pulses.max_leading_gap_ns={leading_gap_ns(p)} must lie between the protocol's "
                          f"widest pulse ({widest} ns) and its shortest low gap ({NS_PER_S - widest} ns): a pulse "
                          "and the gap after it could not be told apart")
    minimum = (("gate_after", params.gate_after, 0), ("min_pulses", params.min_pulses, 2),
               ("batch_rows", params.batch_rows, 1), ("accuracy_step_ns", params.accuracy_step_ns, 1),
               ("coded_pps.rate_window", c.rate_window, 2), ("coded_pps.base_window", c.base_window, 1),
               ("coded_pps.min_votes", c.min_votes, 1), ("coded_pps.run_span_s", c.run_span_s, 1))
    for name, value, least in minimum:
        if value < least:
            raise ConfigError(f"{where}: {name}={value} must be >= {least}")
    if params.lidar_prelock_rate_window_s <= 0 or params.lidar_prelock_max_grid_rms_ns <= 0:
        raise ConfigError(f"{where}: lidar_prelock_rate_window_s={params.lidar_prelock_rate_window_s} and "
                          f"lidar_prelock_max_grid_rms_ns={params.lidar_prelock_max_grid_rms_ns} must be > 0")
    if params.max_extrapolation_s < 0 or params.gate_sigma <= 0:
        raise ConfigError(f"{where}: max_extrapolation_s={params.max_extrapolation_s} must be >= 0 and "
                          f"gate_sigma={params.gate_sigma} > 0")
