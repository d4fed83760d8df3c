"""`octo clock-sync` (`run`): decode output (device clocks) -> per-sensor clock maps, QA, and every stream on the main
clock.

Inputs (`stages.clock_sync.STAGE`): `decoded` (the decode output), `rig` (the rig bundle: sensors, the coded-PPS
protocol `pps`, Kalman noise), optionally `truth` (the simulator's truth: then each fitted clock's accuracy is
measured, `accuracy`). Parameters: `config.ClockSyncParams` (`params.yaml: clock_sync`).

Per sensor of the rig (`sync.kind`): pulse extraction from the decoded shards and coded-PPS second assignment
(`pulse_sources`, with the rig's protocol), an affine Kalman filter + RTS smoother with the rig's R and Q
(`kalman`), and the map with bounded, flagged extrapolation (`main_clock`). The VectorNav is synced first: its
SyncIn pulses, seen on the host (bag record) clock, give the host clock fit that maps GPS and CAN (as the paper's
"system clock") and gives the coarse main times other sensors' coded-PPS decode anchors with.

Output (one shard directory, `_manifest.json` last):

- `clock/<sensor>/` and `clock/host/` (CLOCK_PULSES, `clock_store`): the fit per pulse;
- `clock_report.json` (`report`): per sensor pulses used / rejected (by reason) / missed seconds, drift,
  innovation and residual RMS; a sensor that cannot be synced (e.g. fewer than `min_pulses` pulses) gets an
  error entry there and a manifest warning, and its streams are left out, while the others are synced;
- every decoded table with `t_ns` (`table_sync`), LiDAR per-column times (`lidar_sync`; columns recorded before the
  Ouster locked to its sync pulse are mapped through the column grid across the lock and flagged `pre_lock`, with
  the map and its estimated error in the report's `<lidar>.pre_lock` and the manifest's stream info), event CD
  events mapped on read through `events_on_main` (or rewritten, `event_strategy`);
- `qa/<sensor>.png` (`qa_figure`): innovation and residual over time, rejected pulses marked; the manifest's
  `qa.figures` lists them (`{label: relative path}`);
- with `truth`: per clock RMS / max error (µs) of the fitted map against the true clock, in `clock_report.json`
  (`accuracy`, per sensor) and in the manifest (`qa.accuracy`, `{"<sensor> clock RMS error (us)": value}`); for
  the Ouster also the error of its pre-lock column times (`"<lidar> pre-lock column time RMS error (us)"`).

Files that are not time series stay in the decode output and are not copied: the camera's `video.mp4` (the
synced `<cam>/frames` table's `frame` column indexes it), the Ouster `metadata.json`, the decoded LiDAR scan
arrays (the synced `scans/scan_<N>.npz` hold only their per-column main times). Event quarantine tables
(untrusted sensor times) are not mapped; `qa.skipped_streams` lists every decoded stream left out and why.

Downstream stages read the output through `stages.clock_sync.api` only.

`run` returns 0, or 1 when `params.strict` is set and a sensor could not be synced. Errors that leave nothing to
sync (no decode output, a rig bundle that does not parse, parameters the rig's protocol makes ambiguous) raise
`OctoError`.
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
from pipeline.errors import ConfigError, ShardError
from pipeline.progress import progress
from pipeline.rig_bundle import RigBundle, load_rig
from pipeline.shards import ShardSet, ShardWriter, open_shards
from pipeline.stage_contract import StageInputs
from schemas.rig import ClockFilterParams, SensorSpec
from schemas.shards import EVENTS_CD_MAIN
from stages.clock_sync import report
from stages.clock_sync.accuracy import accuracy_qa, clock_accuracy, prelock_accuracy
from stages.clock_sync.clock_store import write_clock
from stages.clock_sync.config import ClockSyncParams, check_params
from stages.clock_sync.events_on_main import cd_mapping_counts, cd_stream, map_cd_batch
from stages.clock_sync.kalman import fit_clock, host_filter, sensor_filter
from stages.clock_sync.layout import QA_STREAM, REPORT_FILE, STAGE_NAME
from stages.clock_sync.lidar_sync import PreLockParams, column_period_ns, sync_imu, sync_scans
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
from stages.decode.api import lidar_metadata
from stages.simulate.api import open_truth

log = logging.getLogger(__name__)

SYNC_ORDER = {"vectornav_syncin": 0}  # the host clock comes from the VectorNav; the others may use it


def run(params: ClockSyncParams, inputs: StageInputs, out: Path) -> int:
    """Sync `inputs["decoded"]` with the rig bundle `inputs["rig"]` into `out` (see the module docstring).

    inputs: `decoded` and `rig` (required), `truth` (optional: the simulator's `truth/` directory, or its run).
    Returns 0, or 1 when `params.strict` and a sensor could not be synced.
    """
    decoded, rig_dir, truth = inputs.get("decoded"), inputs.get("rig"), inputs.get("truth")
    if decoded is None or rig_dir is None:
        missing = [name for name, path in (("decoded", decoded), ("rig", rig_dir)) if path is None]
        raise ConfigError(f"octo clock-sync: input(s) {missing} missing; give --decoded (the decode output) and "
                          "--rig (the rig bundle directory)")
    src = open_shards(decoded, stage="decode")
    rig = load_rig(rig_dir)
    check_params(params, rig.rig.pps, f"clock_sync parameters with the protocol of {Path(rig_dir) / 'rig.yaml'}")
    truth_run = None
    shard_inputs = {"decoded": Path(decoded), "rig": Path(rig_dir)}
    if truth is not None:
        truth_run = open_truth(truth)
        shard_inputs["truth"] = truth_run.directory
    with ShardWriter(out, STAGE_NAME, to_jsonable(params), shard_inputs) as shards:
        job = ClockSyncRun(src, rig, params, shards)
        job.fit_clocks()
        job.map_streams()
        if truth_run is not None:
            job.measure_accuracy(truth_run)
        job.finish()
        errors = list(job.errors)
    for line in errors:
        log.warning("%s: %s", decoded, line)
    return 1 if params.strict and errors else 0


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
        self.accuracy: dict[str, dict[str, Any]] = {}
        self.prelock_columns: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}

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
        fit = fit_clock(pulses.t_dev_ns, pulses.t_ns, params.r_var_s2, params.q_diag, p0=self.params.kalman_p0,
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
        protocol = self.rig.rig.pps
        if kind == "vectornav_syncin":
            try:
                times = vectornav_times(self.src, name)
                imu = vectornav_pulses(times, name, protocol, self.params)
                self._add(name, kind, imu, params)
            except (PulseSourceError, ValueError) as err:
                if HOST not in self.clocks:
                    self.host_entry = report.error_entry("host", f"its reference VectorNav {name!r} failed: {err}")
                raise
            if HOST not in self.clocks:
                try:
                    self._add(HOST, "host", host_pulses(times, imu, self.params),
                              host_filter(self.rig.rig.host_clock_filter))
                    self.host_entry["reference"] = name
                except (PulseSourceError, ValueError) as err:
                    self.host_entry = report.error_entry("host", f"host clock from {name!r}: {err}")
        elif kind == "event_trigger":
            self._add(name, kind, event_trigger_pulses(self.src, name, self._host(), protocol, self.params), params)
        elif kind == "flir_line_status":
            self._add(name, kind, flir_pulses(self.src, name, self._host(), protocol, self.params), params)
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
        for name, spec in progress(sensors, total=len(sensors), desc="clock_sync fit", unit="sensor"):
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
                self.figures[f"{name} clock fit: innovation and residual"] = entry["figure"]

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
        self.streams[stream] = sync_table(self.src, stream, self.shards, rule, clock, self.params.batch_rows)

    def _map_lidar(self, sensor: str, table: str, stream: str) -> None:
        c = self.clocks[sensor]
        assert c.lock_dev_ns is not None
        jump = self.params.lidar_lock_jump_ns
        if table == "scans":
            spec = self.rig.rig.sensors[sensor]
            prelock = PreLockParams(self.params.lidar_prelock, self.params.lidar_prelock_rate_window_s,
                                    self.params.lidar_prelock_max_grid_rms_ns, sensor_filter(spec).r_var_s2)
            period_ns: float | None = None
            try:
                period_ns = column_period_ns(lidar_metadata(self.src, sensor))
            except (ShardError, ValueError) as err:
                self.shards.warn(f"{stream}: pre-lock columns left unmapped: {err}")
            collect = self.prelock_columns.setdefault(sensor, [])
            info = sync_scans(self.src, sensor, self.shards, c.clock, c.lock_dev_ns, jump, prelock, period_ns,
                              collect)
            for line in info.pop("warnings"):
                self.shards.warn(line)
            self.streams[stream] = info
            if sensor in self.entries:
                self.entries[sensor]["pre_lock"] = info["pre_lock"]
        elif table == "imu":
            self.streams[stream] = sync_imu(self.src, stream, self.shards, sensor, c.clock, c.lock_dev_ns, jump,
                                            self.params.batch_rows)

    def _map_events(self, sensor: str) -> None:
        clock = self.clocks[sensor].clock
        stream = cd_stream(sensor)
        info: dict[str, Any] = {"strategy": self.params.event_strategy, "clock": sensor,
                                "api": "stages.clock_sync.api.iter_events_on_main"}
        if self.params.event_strategy == "rewrite":
            writer = self.shards.table(stream, EVENTS_CD_MAIN)
            n = n_drop = n_extrap = 0
            batches = self.src.iter_batches(stream, columns=["t_us", "x", "y", "p"], batch_rows=self.params.batch_rows)
            total = -(-int(self.src.streams[stream]["rows"]) // self.params.batch_rows)
            for batch in progress(batches, total=total, desc=f"clock_sync {stream}", unit="batch"):
                mapped, dropped, extrap = map_cd_batch(batch, clock)
                writer.append(pa.Table.from_batches([mapped]))
                n, n_drop, n_extrap = n + batch.num_rows, n_drop + dropped, n_extrap + extrap
            info.update(events=n, unmapped_events=n_drop, extrapolated_events=n_extrap)
        else:
            info.update(cd_mapping_counts(self.src, sensor, clock))
        self.events[sensor] = info

    def map_streams(self) -> None:
        """Every decoded stream of a synced sensor, on the main clock."""
        streams = [(s, r) for s, r in sorted(self.src.streams.items()) if "/" in s]  # not the per-sensor summaries
        for stream, record in progress(streams, total=len(streams), desc="clock_sync map", unit="stream"):
            self._map_stream(stream, record)

    # ------------------------------------------------------------------------------------------- accuracy
    def measure_accuracy(self, truth: ShardSet) -> None:
        """Every fitted clock against the simulator's true clock (`accuracy.clock_accuracy`)."""
        for name, c in self.clocks.items():
            spec = self.rig.rig.sensors.get(name)
            kind = spec.sync.kind if spec is not None else HOST
            try:
                self.accuracy[name] = clock_accuracy(c.clock, kind, truth, self.params.accuracy_step_ns)
                if name in self.prelock_columns:
                    self.accuracy[name]["pre_lock"] = prelock_accuracy(self.prelock_columns[name], truth)
            except (ShardError, KeyError, ValueError) as err:  # truth without this clock's map: say so, go on
                self.accuracy[name] = {"error": f"no accuracy against {truth.directory}: {err}"}
                self.shards.warn(f"clock {name!r}: {self.accuracy[name]['error']}")
            entry = self.host_entry if name == HOST else self.entries[name]
            entry["accuracy"] = self.accuracy[name]

    # ------------------------------------------------------------------------------------------- report
    def finish(self) -> None:
        """clock_report.json, manifest info, counts and QA."""
        doc = {"sensors": dict(sorted(self.entries.items())), "host": self.host_entry, "errors": self.errors,
               "params": to_jsonable(self.params), "pps": to_jsonable(self.rig.rig.pps)}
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
        if self.accuracy:
            self.shards.qa["accuracy"] = accuracy_qa(self.accuracy)


def _summary(entry: dict[str, Any]) -> dict[str, Any]:
    keys = ("error", "pulses_used", "rejected_total", "n_missed_seconds", "drift_ppm", "residual_rms_ns")
    return {k: entry[k] for k in keys if k in entry}


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"cannot store {type(value).__name__} in clock_report.json")
