"""`octo clock-sync`: decode output (device clocks) -> per-sensor clock maps, QA, and every stream on the main clock.

Per sensor of the rig (`sync.kind`): pulse extraction from the decoded shards and coded-PPS second assignment
(`pulse_sources`), an affine Kalman filter + RTS smoother with the rig's R and Q (`config`, `kalman`), and the
map with bounded, flagged extrapolation (`main_clock`). The VectorNav is synced first: its SyncIn pulses, seen
on the host (bag record) clock, give the host clock fit that maps GPS and CAN (as the paper's "system clock")
and gives the coarse main times other sensors' coded-PPS decode anchors with.

Output (one shard directory, `_manifest.json` last):

- `clock/<sensor>/` and `clock/host/` (CLOCK_PULSES, `clock_store`): the fit per pulse;
- `clock_report.json` (`report`): per sensor pulses used / rejected (by reason) / missed seconds, drift,
  innovation and residual RMS; a sensor that cannot be synced (e.g. fewer than `min_pulses` pulses) gets an
  error entry there and a manifest warning, and its streams are left out, while the others are synced;
- every decoded table with `t_ns` (`table_sync`), LiDAR per-column times (`lidar_sync`), event CD events
  mapped on read through `events_on_main` (or rewritten, `event_strategy`);
- `qa/<sensor>.png` (`qa_figure`): innovation and residual over time, rejected pulses marked.

Files that are not time series stay in the decode output and are not copied: the camera's `video.mp4` (the
synced `<cam>/frames` table's `frame` column indexes it), the Ouster `metadata.json`, the decoded LiDAR scan
arrays (the synced `scans/scan_<N>.npz` hold only their per-column main times). Event quarantine tables
(untrusted sensor times) are not mapped; `qa.skipped_streams` lists every decoded stream left out and why.

`run_clock_sync` returns 0, or 1 when `strict` is set and a sensor could not be synced. Errors that leave nothing
to sync (no decode output, a rig bundle that does not parse) raise `OctoError`.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from pipeline.config import to_jsonable
from pipeline.shards import ShardSet, ShardWriter, open_shards
from schemas.rig import RigBundle, SensorSpec, load_rig
from schemas.shards import EVENTS_CD_MAIN
from stages.clock_sync import report
from stages.clock_sync.clock_store import write_clock
from stages.clock_sync.config import ClockSyncParams, host_filter, sensor_filter
from stages.clock_sync.events_on_main import cd_mapping_counts, cd_stream, map_cd_batch
from stages.clock_sync.kalman import ClockFilterParams, fit_clock
from stages.clock_sync.lidar_sync import sync_imu, sync_scans
from stages.clock_sync.main_clock import MainClock
from stages.clock_sync.pulse_sources import (
    PulseSourceError,
    SensorPulses,
    event_trigger_pulses,
    flir_pulses,
    host_pulses,
    ouster_sync_pulses,
    vectornav_pulses,
    vectornav_times,
)
from stages.clock_sync.qa_figure import write_qa_figure
from stages.clock_sync.table_sync import HOST, TableRule, joined_times, sync_table, table_rule, table_schema

log = logging.getLogger(__name__)

STAGE = "clock_sync"
REPORT_FILE = "clock_report.json"
QA_STREAM = "qa"
NS_PER_S = 1_000_000_000
SYNC_ORDER = {"vectornav_syncin": 0}  # the host clock comes from the VectorNav; the others may use it


def run_clock_sync(decoded: Path, rig_dir: Path, out: Path, params: ClockSyncParams | None = None,
                   strict: bool = False) -> int:
    """Sync the decode output `decoded` with the rig bundle `rig_dir` into `out` (see the module docstring)."""
    params = params or ClockSyncParams()
    src = open_shards(decoded, stage="decode")
    rig = load_rig(rig_dir)
    with ShardWriter(out, STAGE, to_jsonable(params), {"decoded": Path(decoded), "rig": Path(rig_dir)}) as shards:
        run = ClockSyncRun(src, rig, params, shards)
        run.fit_clocks()
        run.map_streams()
        run.finish()
        errors = list(run.errors)
    for line in errors:
        log.warning("%s: %s", decoded, line)
    return 1 if strict and errors else 0


@dataclass(frozen=True)
class _Clock:
    """A fitted sensor clock; for the Ouster also the device time of its first (locking) sync pulse."""

    clock: MainClock
    lock_dev_ns: int | None = None


class ClockSyncRun:
    """One clock_sync run over one decode output, in three steps: `fit_clocks`, `map_streams`, `finish`."""

    def __init__(self, src: ShardSet, rig: RigBundle, params: ClockSyncParams, shards: ShardWriter) -> None:
        self.src, self.rig, self.params, self.shards = src, rig, params, shards
        self.clocks: dict[str, _Clock] = {}
        self.entries: dict[str, dict[str, Any]] = {}
        self.host_entry: dict[str, Any] = report.error_entry("host", "no VectorNav sensor with SyncIn pulses")
        self.errors: list[str] = []
        self.streams: dict[str, dict[str, Any]] = {}
        self.skipped: dict[str, str] = {}
        self.events: dict[str, dict[str, Any]] = {}
        self.figures: dict[str, str] = {}

    # ------------------------------------------------------------------------------------------- clocks
    def _error(self, sensor: str, kind: str, message: str) -> None:
        text = f"sensor {sensor!r} not synced: {message}"
        self.errors.append(text)
        self.shards.warn(text)
        self.entries[sensor] = report.error_entry(kind, message)

    def _fit(self, name: str, pulses: SensorPulses, params: ClockFilterParams) -> MainClock:
        if pulses.t_ns.size < self.params.min_pulses:
            counts = pulses.decode.counts() if pulses.decode is not None else {}
            raise PulseSourceError(
                f"{pulses.t_ns.size} pulses assigned a main second, need >= {self.params.min_pulses} "
                f"(decode statuses {dict((k, v) for k, v in counts.items() if v)}); check that the sensor sees "
                "the Teensy line named in rig.yaml and that the recording spans the first coded run"
            )
        fit = fit_clock(pulses.t_dev_ns, pulses.t_ns, params.r_var_s2, params.q_diag,
                        gate_sigma=self.params.gate_sigma, gate_after=self.params.gate_after)
        return MainClock(name, fit, self.params.max_extrapolation_ns)

    def _add(self, name: str, kind: str, pulses: SensorPulses, params: ClockFilterParams,
             lock_dev_ns: int | None = None) -> None:
        clock = self._fit(name, pulses, params)
        self.clocks[name] = _Clock(clock, lock_dev_ns)
        entry = report.sensor_entry(kind, params, pulses, clock.fit)
        if name == HOST:
            self.host_entry = entry
        else:
            self.entries[name] = entry

    def _host(self) -> MainClock | None:
        return self.clocks[HOST].clock if HOST in self.clocks else None

    def _sync_sensor(self, name: str, spec: SensorSpec) -> None:
        kind = spec.sync.kind
        params = sensor_filter(spec)
        if kind == "vectornav_syncin":
            try:
                times = vectornav_times(self.src, name)
                imu = vectornav_pulses(times, name)
                self._add(name, kind, imu, params)
            except (PulseSourceError, ValueError) as err:
                if HOST not in self.clocks:
                    self.host_entry = report.error_entry("host", f"its reference VectorNav {name!r} failed: {err}")
                raise
            if HOST not in self.clocks:
                try:
                    self._add(HOST, "host", host_pulses(times, imu), host_filter(self.rig.rig.host_clock_filter))
                    self.host_entry["reference"] = name
                except (PulseSourceError, ValueError) as err:
                    self.host_entry = report.error_entry("host", f"host clock from {name!r}: {err}")
        elif kind == "event_trigger":
            self._add(name, kind, event_trigger_pulses(self.src, name, self._host()), params)
        elif kind == "flir_line_status":
            self._add(name, kind, flir_pulses(self.src, name, self._host()), params)
        elif kind == "ouster_sync_pulse_in":
            pulses, _ = ouster_sync_pulses(self.src, name, self._host())
            self._add(name, kind, pulses, params, lock_dev_ns=int(pulses.t_dev_ns[0]))
        elif kind == "host":
            if HOST not in self.clocks:
                raise PulseSourceError(f"it uses the host clock, which was not fitted: {self.host_entry['error']}")
            self.entries[name] = {"status": "ok", "kind": kind, "clock": HOST}

    def fit_clocks(self) -> None:
        """Pulses, coded-PPS decode and Kalman fit of every sensor (the VectorNav first); clocks written."""
        sensors = sorted(self.rig.rig.sensors.items(), key=lambda kv: SYNC_ORDER.get(kv[1].sync.kind, 1))
        for name, spec in sensors:
            try:
                self._sync_sensor(name, spec)
            except (PulseSourceError, ValueError) as err:
                self._error(name, spec.sync.kind, str(err))
        for name, c in self.clocks.items():
            write_clock(self.shards, name, c.clock.fit)
            if self.params.qa_figures:
                entry = self.host_entry if name == HOST else self.entries[name]
                summary = (f"{entry['pulses_used']} pulses used, {entry['rejected_total']} rejected, "
                           f"{entry['n_missed_seconds']} missed s, drift {entry['drift_ppm']:.2f} ppm, "
                           f"residual RMS {entry['residual_rms_ns'] / 1e3:.2f} µs")
                path = self.shards.add_file(QA_STREAM, f"{name}.png")
                write_qa_figure(path, name, c.clock.fit, self.params.gate_sigma, summary, entry["missed_seconds"])
                entry["figure"] = f"{QA_STREAM}/{name}.png"
                self.figures[name] = entry["figure"]

    # ------------------------------------------------------------------------------------------- streams
    def _clock_of(self, sensor: str) -> MainClock | None:
        c = self.clocks.get(sensor)
        return c.clock if c is not None else None

    def _rule(self, sensor: str, kind: str, table: str, stream: str) -> TableRule | None:
        names = table_schema(self.src, stream).names
        if kind == "vectornav_imu" and table == "imu":
            t = self.src.read_table(f"{sensor}/time", ["header_stamp_ns", "timestartup_ns"])
            lookup = joined_times("header_stamp_ns", t.column("header_stamp_ns").to_numpy(),
                                  t.column("timestartup_ns").to_numpy())
            return TableRule(sensor, "timestartup_ns of the time row with equal header_stamp_ns", lookup, True)
        return table_rule(sensor, kind, table, names)

    def _map_stream(self, stream: str, record: dict[str, Any]) -> None:
        sensor, _, table = stream.partition("/")
        spec = self.rig.rig.sensors.get(sensor)
        kind = spec.kind if spec is not None else ""
        if sensor in self.entries and self.entries[sensor]["status"] == "error":
            self.skipped[stream] = f"sensor {sensor!r} not synced"
            return
        if table.startswith("quarantine/"):
            self.skipped[stream] = "quarantined sensor times are untrusted"
            return
        if kind == "ouster_lidar" and table in ("scans", "index", "imu"):
            self._map_lidar(sensor, table, stream)
            return
        if kind == "event_camera" and table == "cd":
            self._map_events(sensor)
            return
        if record["kind"] != "parquet":
            self.skipped[stream] = f"{record['kind']} stream: not a time series"
            return
        rule = self._rule(sensor, kind, table, stream)
        clock = self._clock_of(rule.clock) if rule is not None else None
        if rule is None or clock is None:
            self.skipped[stream] = "no device time to map" if rule is None else f"clock {rule.clock!r} not fitted"
            return
        self.streams[stream] = sync_table(self.src, stream, self.shards, rule, clock)

    def _map_lidar(self, sensor: str, table: str, stream: str) -> None:
        c = self.clocks[sensor]
        assert c.lock_dev_ns is not None
        if table == "scans":
            self.streams[stream] = sync_scans(self.src, sensor, self.shards, c.clock, c.lock_dev_ns)
        elif table == "imu":
            self.streams[stream] = sync_imu(self.src, stream, self.shards, sensor, c.clock, c.lock_dev_ns)

    def _map_events(self, sensor: str) -> None:
        clock = self.clocks[sensor].clock
        stream = cd_stream(sensor)
        info: dict[str, Any] = {"strategy": self.params.event_strategy, "clock": sensor,
                                "api": "stages.clock_sync.events_on_main.iter_events_on_main"}
        if self.params.event_strategy == "rewrite":
            writer = self.shards.table(stream, EVENTS_CD_MAIN)
            n = n_drop = n_extrap = 0
            for batch in self.src.iter_batches(stream, columns=["t_us", "x", "y", "p"]):
                mapped, dropped, extrap = map_cd_batch(batch, clock)
                writer.append(pa.Table.from_batches([mapped]))
                n, n_drop, n_extrap = n + batch.num_rows, n_drop + dropped, n_extrap + extrap
            info.update(events=n, unmapped_events=n_drop, extrapolated_events=n_extrap)
        else:
            info.update(cd_mapping_counts(self.src, sensor, clock))
        self.events[sensor] = info

    def map_streams(self) -> None:
        """Every decoded stream of a synced sensor, on the main clock."""
        for stream, record in sorted(self.src.streams.items()):
            if "/" not in stream:
                continue  # the per-sensor summary record of the decode manifest
            self._map_stream(stream, record)

    # ------------------------------------------------------------------------------------------- report
    def finish(self) -> None:
        """clock_report.json, manifest info, counts and QA."""
        doc = {"sensors": dict(sorted(self.entries.items())), "host": self.host_entry, "errors": self.errors,
               "params": to_jsonable(self.params)}
        (self.shards.path / REPORT_FILE).write_text(json.dumps(doc, indent=2, sort_keys=True, default=_json_default))
        for stream, info in self.streams.items():
            rows = info.get("rows", info.get("mapped_columns", 0))
            self.shards.count(stream, "unmapped", int(info.get("unmapped_rows", info.get("unmapped_columns", 0))))
            self.shards.set_info(stream, **info)
            log.debug("%s: %d rows on the main clock", stream, rows)
        self.shards.qa.update({
            "report": REPORT_FILE,
            "sensors": {n: {k: e[k] for k in ("status", "kind") if k in e} | _summary(e)
                        for n, e in self.entries.items()},
            "host": _summary(self.host_entry) | {"status": self.host_entry["status"]},
            "errors": self.errors,
            "events": self.events,
            "skipped_streams": self.skipped,
            "figures": self.figures,
        })


def _summary(entry: dict[str, Any]) -> dict[str, Any]:
    keys = ("error", "pulses_used", "rejected_total", "n_missed_seconds", "drift_ppm", "residual_rms_ns")
    return {k: entry[k] for k in keys if k in entry}


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"cannot store {type(value).__name__} in clock_report.json")
