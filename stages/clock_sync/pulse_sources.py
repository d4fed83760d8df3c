"""PPS pulses of each sensor from the decode stage's shards, with their main seconds (device clocks, int64 ns).

| sync kind (rig.yaml) | decoded table | extraction (`pulses`) | seconds (`coded_pps`) |
|---|---|---|---|
| event_trigger | `<s>/trigger` (t_us, edge, id) | `event_pulses`: leading edge, width | `decode_width_coded` |
| flir_line_status | `<s>/meta` (camera_time, exposure, line_status) | `flir_edges`: Line2 rise | `decode_split_coded` |
| vectornav_syncin | `<s>/time` (timestartup, timesyncin) | `imu_edges`: exact edge times | `decode_split_coded` |
| ouster_sync_pulse_in | `<s>/time_status` (timestamp_time, locked) | `ouster_pulses` | the pulse-locked model |
| host (GPS, CAN) | the VectorNav's `<s>/time` record times | `host_edge_times` of its assigned edges | the IMU's |

Coarse main times (`approx_t_ns`, which let the coded-PPS decoder anchor a stream that starts after the first
coded run) come from the host clock fit when it exists: event triggers via the packet table (last sensor time of
a packet -> its record time), FLIR edges via the meta rows' record times, Ouster polls via their answer stamps.

The coded-PPS protocol (`schemas.rig.PpsProtocol`, the rig's `pps`) and the tolerances (`config.ClockSyncParams`:
`coded_pps`, `pulses`) are passed in by the stage.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pipeline.shards import ShardSet
from schemas.rig import PpsProtocol
from schemas.units import NS_PER_S, NS_PER_US
from stages.clock_sync import coded_pps, pulses
from stages.clock_sync.config import ClockSyncParams, leading_gap_ns
from stages.clock_sync.main_clock import MainClock, coarse_main_ns

logger = logging.getLogger(__name__)

DEFAULT_PARAMS = ClockSyncParams()
DEFAULT_PROTOCOL = PpsProtocol()

class PulseSourceError(ValueError):
    """A sensor's decoded shards do not give pulses (missing table, no edges, undecidable polarity)."""


@dataclass(frozen=True)
class SensorPulses:
    """Assigned pulses of one sensor.

    t_dev_ns, t_ns: (P,) int64 device and main ns of the assigned pulses, sorted. decode: the coded-PPS
    result over every detected pulse/edge (None for the Ouster, whose seconds come from its clock model).
    info: JSON-able extraction facts for the report.
    """

    t_dev_ns: np.ndarray
    t_ns: np.ndarray
    decode: coded_pps.PulseDecode | None
    info: dict[str, Any] = field(default_factory=dict)


def _table(shards: ShardSet, stream: str, columns: list[str]) -> dict[str, np.ndarray]:
    if stream not in shards.streams:
        raise PulseSourceError(
            f"{shards.directory}: no decoded stream {stream!r}; the sensor's topic was not in the bag or the rig "
            "names another topic (check rig.yaml and the decode manifest)"
        )
    table = shards.read_table(stream, columns)
    return {c: table.column(c).to_numpy(zero_copy_only=False) for c in columns}


def _from_decode(dec: coded_pps.PulseDecode, info: dict[str, Any]) -> SensorPulses:
    d, t = dec.accepted()
    return SensorPulses(d, t, dec, info)


def event_trigger_pulses(shards: ShardSet, sensor: str, host: MainClock | None,
                         protocol: PpsProtocol = DEFAULT_PROTOCOL,
                         params: ClockSyncParams = DEFAULT_PARAMS) -> SensorPulses:
    """Width-coded pulses of an event camera from its clean trigger table."""
    trig = _table(shards, f"{sensor}/trigger", ["t_us", "edge", "id"])
    if trig["t_us"].size == 0:
        raise PulseSourceError(f"{sensor}: the decoded trigger table is empty; no PPS reached the trigger input")
    try:
        rise, width = pulses.event_pulses(trig["t_us"], trig["edge"], trig["id"],
                                          dup_window_us=params.pulses.trigger_dup_window_us,
                                          max_leading_gap_ns=leading_gap_ns(params.pulses))
    except ValueError as err:
        raise PulseSourceError(f"{sensor}: {err}") from None
    approx = None
    if host is not None and rise.size:
        pk = _table(shards, f"{sensor}/packets", ["last_t_us", "log_time_ns"])
        has = pk["last_t_us"] >= 0
        if has.sum() >= 2:
            approx = coarse_main_ns(rise, pk["last_t_us"][has] * NS_PER_US, pk["log_time_ns"][has], host)
    dec = coded_pps.decode_width_coded(rise, width, approx_t_ns=approx, params=params.coded_pps, protocol=protocol)
    return _from_decode(dec, {"trigger_edges": int(trig["t_us"].size), "coarse_times": approx is not None})


def flir_pulses(shards: ShardSet, sensor: str, host: MainClock | None, protocol: PpsProtocol = DEFAULT_PROTOCOL,
                params: ClockSyncParams = DEFAULT_PARAMS) -> SensorPulses:
    """Split-coded pulses of a FLIR camera from its metadata table (Line2 = bit 2 of line_status)."""
    meta = _table(shards, f"{sensor}/meta", ["camera_time_ns", "exposure_time_us", "line_status", "log_time_ns"])
    cam = meta["camera_time_ns"]
    if cam.size < 2:
        raise PulseSourceError(f"{sensor}: {cam.size} metadata rows; the FLIR meta topic is empty")
    _, first = np.unique(cam, return_index=True)  # sorted by camera time, repeated rows dropped
    n_repeat = cam.size - first.size
    cam, expo, status, log = (meta[c][first] for c in ("camera_time_ns", "exposure_time_us", "line_status",
                                                       "log_time_ns"))
    edges = pulses.flir_edges(cam, expo, status)
    approx = None
    if host is not None and edges.size:
        approx = coarse_main_ns(edges, cam - expo.astype(np.int64) * NS_PER_US, log, host)
    dec = coded_pps.decode_split_coded(edges, approx_t_ns=approx, params=params.coded_pps, protocol=protocol)
    return _from_decode(dec, {"frames": int(cam.size), "repeated_frames": int(n_repeat),
                              "line2_rises": int(edges.size), "coarse_times": approx is not None})


@dataclass(frozen=True)
class VectorNavTimes:
    """The VectorNav time table, sorted by timestartup: (N,) int64 timestartup, timesyncin, record ns."""

    timestartup_ns: np.ndarray
    timesyncin_ns: np.ndarray
    log_time_ns: np.ndarray


def vectornav_times(shards: ShardSet, sensor: str) -> VectorNavTimes:
    """The `<sensor>/time` (TimeGroup) table, sorted by device time, repeated samples dropped."""
    t = _table(shards, f"{sensor}/time", ["timestartup_ns", "timesyncin_ns", "log_time_ns"])
    _, first = np.unique(t["timestartup_ns"], return_index=True)
    return VectorNavTimes(t["timestartup_ns"][first], t["timesyncin_ns"][first], t["log_time_ns"][first])


def vectornav_pulses(times: VectorNavTimes, sensor: str, protocol: PpsProtocol = DEFAULT_PROTOCOL,
                     params: ClockSyncParams = DEFAULT_PARAMS) -> SensorPulses:
    """Split-coded SyncIn pulses of a VectorNav: exact edge times ``timestartup - timesyncin``."""
    edges = pulses.imu_edges(times.timestartup_ns, times.timesyncin_ns, params.pulses.imu_same_edge_tol_ns)
    if edges.size == 0:
        raise PulseSourceError(f"{sensor}: timesyncin never resets; no SyncIn edge reached the VectorNav")
    dec = coded_pps.decode_split_coded(edges, params=params.coded_pps, protocol=protocol)
    return _from_decode(dec, {"samples": int(times.timestartup_ns.size), "syncin_edges": int(edges.size)})


def host_pulses(times: VectorNavTimes, imu: SensorPulses, params: ClockSyncParams = DEFAULT_PARAMS) -> SensorPulses:
    """Host (bag record clock) times of the VectorNav's assigned pulses: the latency floor of their samples."""
    host = pulses.host_edge_times(times.log_time_ns, times.timestartup_ns, times.timesyncin_ns, imu.t_dev_ns,
                                  window_ns=params.pulses.host_edge_window_ns,
                                  same_edge_tol_ns=params.pulses.imu_same_edge_tol_ns)
    seen = host >= 0
    info = {"imu_pulses": int(imu.t_dev_ns.size), "unseen": int((~seen).sum())}
    return SensorPulses(host[seen], imu.t_ns[seen], None, info)


def ouster_sync_pulses(shards: ShardSet, sensor: str, host: MainClock | None) -> tuple[SensorPulses, int]:
    """Pulses of an Ouster in SYNC_PULSE_IN mode implied by its TimeStatus polls; also the second offset c."""
    ts = _table(shards, f"{sensor}/time_status", ["timestamp_time_ns", "sync_pulse_locked", "stamp_ns"])
    approx = None
    if host is not None and ts["stamp_ns"].size:
        approx = host.map_coarse(ts["stamp_ns"])
    try:
        res = pulses.ouster_pulses(ts["timestamp_time_ns"], ts["sync_pulse_locked"].astype(bool), approx)
    except ValueError as err:
        raise PulseSourceError(f"{sensor}: {err}") from None
    info = {"polls": int(ts["stamp_ns"].size), "polls_locked": res.n_polls_locked,
            "polls_rejected": res.n_polls_rejected, "second_offset": res.second_offset,
            "coarse_times": approx is not None}
    return SensorPulses(res.t_dev_ns, res.second * NS_PER_S, None, info), res.second_offset
