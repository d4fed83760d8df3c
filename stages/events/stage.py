"""`octo events`: every event camera's CD events -> filter-bank frames at the sample times, with QA.

Per event camera of the rig (or `params.cameras`), one pass over its events on the main clock
(`stages.clock_sync.api.iter_events_on_main`, chunks of `batch_rows`): rectify, denoise, filter bank, readout
(`camera_run`). Output (one shard directory, `_manifest.json` last):

- `<camera>/bank/frames_NNNNNN.npz` and `<camera>/frames/` (`frame_store`), read with `stages.events.api`;
- `<camera>/geometry/geometry.npz`: the rectification table `lut` (H*W,) int32, `K` (3, 3) and `rect_R_cam` (3, 3);
- `qa/<camera>.png` (channels beside the RGB frame at a few sample times) and `qa/<camera>_preview.mp4` (the
  bank at the left RGB rate), listed in `qa.figures` as {label: path relative to the output};
- `qa.accuracy` (flat): with truth, `<camera>.noise_removed_rate` and `<camera>.signal_kept_rate`;
- per camera counts (events, out-of-order, outside the image, denoised, samples outside the event span).

Bad input policy. Stops with an `OctoError` naming the file and the fix: no rig.yaml or a camera without
calibration; an incomplete decode / clock_sync output; `readout: lidar` without a LiDAR or left RGB camera in the
rig or their tables in the synced output. Skipped with a counted warning: a camera with no events (no frames
written), a camera clock_sync could not sync. Kept with a counted warning: samples outside a camera's event span
(frames flagged `in_span = false`; before the first event they are zero), unpaired LiDAR scans, values clipped
to the float16 range. `strict: true` makes any warning exit 1.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.config import to_jsonable
from pipeline.errors import ConfigError, OctoError, ShardError
from pipeline.progress import progress
from pipeline.rig_bundle import RigBundle, load_rig
from pipeline.shards import ShardWriter
from pipeline.stage_contract import StageInputs
from schemas.units import NS_PER_S
from stages.clock_sync import api as sync_api
from stages.events import STAGE
from stages.events.camera_run import EventChunk, run_camera
from stages.events.frame_store import BANK_STREAM, FRAMES_TABLE, GEOMETRY_STREAM, FrameShardWriter, shard_name
from stages.events.noise_truth import NoiseTruth
from stages.events.params import EventsParams, check_params
from stages.events.preview import PreviewWriter, qa_figure
from stages.events.readout import RateGrid, Samples, SampleTable, lidar_samples
from stages.events.rectify import PixelMap, build_pixel_maps

log = logging.getLogger(__name__)

QA_STREAM = "qa"


def _sensor_of(rig: RigBundle, kind: str, role: str | None = None) -> str | None:
    names = sorted(n for n, s in rig.rig.sensors.items() if s.kind == kind and (role is None or s.role == role))
    return names[0] if names else None


def _rgb_frames(synced: Any, rig: RigBundle) -> tuple[str | None, np.ndarray, np.ndarray]:
    """(left RGB camera, frame indices (F,), mid-exposure main times (F,)), time-sorted; empty when absent."""
    cam = _sensor_of(rig, "flir_camera", "left") or _sensor_of(rig, "flir_camera")
    empty = np.zeros(0, dtype=np.int64)
    if cam is None or f"{cam}/frames" not in sync_api.synced_tables(synced):
        return cam, empty, empty
    table = sync_api.read_synced_table(synced, f"{cam}/frames", ["frame", "t_ns"])
    frame, t_ns = table["frame"].to_numpy(), table["t_ns"].to_numpy()
    order = np.argsort(t_ns, kind="stable")
    return cam, frame[order].astype(np.int64), t_ns[order].astype(np.int64)


def _output_samples(params: EventsParams, synced: Any, rig: RigBundle, rgb_cam: str | None, rgb_frame: np.ndarray,
                    rgb_t_ns: np.ndarray, shards: ShardWriter) -> SampleTable:
    if params.readout == "rate":
        return SampleTable.empty()
    lidar = _sensor_of(rig, "ouster_lidar")
    where = f"{rig.directory / 'rig.yaml'}"
    if lidar is None or rgb_cam is None:
        raise ConfigError(f"{where}: readout: lidar pairs LiDAR scans with left RGB frames, but the rig has "
                          f"{'no LiDAR' if lidar is None else 'no RGB camera'}; set events.readout: rate")
    if rgb_t_ns.size == 0:
        raise ConfigError(f"{sync_api.open_synced(synced).directory}: no synced frame table {rgb_cam}/frames; "
                          "rerun clock_sync, or set events.readout: rate")
    try:
        index = sync_api.lidar_scan_index(synced, lidar)
    except ShardError as err:
        raise ConfigError(f"{err}; readout: lidar needs the LiDAR scan times (or set events.readout: rate)") from None
    table, counts = lidar_samples(index["scan"].to_numpy(), index["last_t_ns"].to_numpy(),
                                  index["n_mapped_columns"].to_numpy() > 0, rgb_frame, rgb_t_ns,
                                  params.max_pair_gap_ns)
    for key, n in counts.items():
        shards.count("samples", key, n)
    lost = counts["scans_without_time"] + counts["scans_without_rgb_frame"]
    if lost:
        shards.warn(f"{lost} of {counts['scans']} LiDAR scans got no sample ({counts['scans_without_time']} without "
                    f"a main time, {counts['scans_without_rgb_frame']} without a left RGB frame within "
                    f"{params.max_pair_gap_ns} ns); see streams.samples.counts")
    return table


def _chunks(first: Any, rest: Iterator[Any]) -> Iterator[EventChunk]:
    yield _chunk(first)
    for batch in rest:
        yield _chunk(batch)


def _chunk(batch: Any) -> EventChunk:
    col = batch.column
    return EventChunk(col("t_ns").to_numpy(), col("x").to_numpy(), col("y").to_numpy(), col("p").to_numpy(),
                      col("t_us").to_numpy())


class EventsRun:
    """The stage's state across cameras (see the module docstring)."""

    def __init__(self, params: EventsParams, inputs: StageInputs, shards: ShardWriter, rig: RigBundle) -> None:
        self.params, self.shards, self.rig = params, shards, rig
        self.decoded, self.synced = Path(str(inputs["decoded"])), Path(str(inputs["synced"]))
        truth = inputs.get("truth")
        self.truth = Path(truth) if truth is not None else None
        self.figures: dict[str, str] = {}
        self.accuracy: dict[str, float] = {}
        empty = np.zeros(0, dtype=np.int64)
        self.rgb_cam: str | None = None
        self.rgb_frame, self.rgb_t_ns, self.samples = empty, empty, SampleTable.empty()

    def cameras(self) -> list[str]:
        event_cams = sorted(n for n, s in self.rig.rig.sensors.items() if s.kind == "event_camera")
        wanted = list(self.params.cameras) or event_cams
        unknown = [c for c in wanted if c not in event_cams]
        if unknown:
            raise ConfigError(f"params.yaml: events.cameras names {unknown}, which are not event cameras of "
                              f"{self.rig.directory / 'rig.yaml'} ({event_cams})")
        return wanted

    def run(self) -> None:
        cams = self.cameras()
        pmaps = build_pixel_maps(self.rig.rig, str(self.rig.directory / "rig.yaml"), cams, self.params.rectify,
                                 self.params.undistort_iterations)
        self.rgb_cam, self.rgb_frame, self.rgb_t_ns = _rgb_frames(self.synced, self.rig)
        self.samples = _output_samples(self.params, self.synced, self.rig, self.rgb_cam, self.rgb_frame,
                                       self.rgb_t_ns, self.shards)
        for cam in cams:
            self.camera(cam, pmaps[cam])
        self.shards.qa["figures"] = self.figures
        self.shards.qa["accuracy"] = self.accuracy

    def _preview(self, cam: str) -> PreviewWriter | None:
        if not self.params.qa_figures or self.rgb_t_ns.size < 2:
            return None
        rate_hz = NS_PER_S / float(np.median(np.diff(self.rgb_t_ns)))
        rel = f"{cam}_preview.mp4"
        path = self.shards.add_file(QA_STREAM, rel)
        self.figures[f"{cam} preview"] = f"{QA_STREAM}/{rel}"
        return PreviewWriter(path, rate_hz, self.params.gamma, self.params.norm, self.params.preview_range,
                             self.params.preview_max_frames)

    def camera(self, cam: str, pmap: PixelMap) -> None:
        p = self.params
        try:
            batches = iter(sync_api.iter_events_on_main(self.decoded, self.synced, cam, p.batch_rows))
            first = next((b for b in batches if b.num_rows), None)
        except ShardError as err:
            self.shards.count(cam, "cameras_skipped")
            self.shards.warn(f"{cam}: skipped, its events cannot be read on the main clock: {err}")
            return
        if first is None:
            self.shards.count(cam, "cameras_skipped")
            self.shards.warn(f"{cam}: no CD events in {self.decoded}/{cam}/cd (on the main clock); no frames written. "
                             "Check that the recording has the camera's topic and clock_sync synced it")
            return
        truth = None
        if self.truth is not None and (self.truth / cam / "cd").is_dir():
            truth = NoiseTruth(self.truth, cam, p.batch_rows)
        preview_t = self.rgb_t_ns[: p.preview_max_frames] if p.qa_figures else np.zeros(0, np.int64)
        grid = RateGrid(p.rate_hz) if p.readout == "rate" else None
        samples = Samples(self.samples, preview_t, grid)
        preview = self._preview(cam)
        sink = FrameShardWriter(self.shards, cam, p, self.samples, self.rgb_t_ns, self.rgb_frame, preview)
        try:
            chunks = progress(_chunks(first, batches), desc=f"events {cam}", unit="chunk")
            model = self.rig.rig.sensors[cam].camera
            assert model is not None  # build_pixel_maps refused a camera without calibration
            result = run_camera(chunks, pmap, (model.width, model.height), p, samples, sink, truth)
        finally:
            sink.close()
            if preview is not None:
                preview.close()
        counts = result.counts
        stream = f"{cam}/{FRAMES_TABLE}"
        for key, value in counts.as_dict().items():
            if not key.startswith("t_"):
                self.shards.count(stream, key, int(value or 0))
        self.shards.count(stream, "clipped_values", sink.clipped_values)
        self.shards.set_info(stream, geometry=pmap.info(), state_bytes=result.state_bytes,
                             event_span_ns=[counts.t_first_ns, counts.t_last_ns], frames=sink.count,
                             shards=sink.shard, channels=len(p.tau_ms), readout=p.readout)
        self.shards.write_npz(f"{cam}/{GEOMETRY_STREAM}", GEOMETRY_STREAM, lut=pmap.lut, K=pmap.K, rect_R_cam=pmap.R)
        outside = counts.samples_before_events + counts.samples_after_events
        if outside:
            self.shards.warn(f"{cam}: {outside} of {counts.output_frames} sample times lie outside its event span "
                             f"[{counts.t_first_ns}, {counts.t_last_ns}] ns ({counts.samples_before_events} before, "
                             f"{counts.samples_after_events} after); their frames are flagged in_span = false")
        if sink.clipped_values:
            self.shards.warn(f"{cam}: {sink.clipped_values} frame values exceeded the float16 range and were clipped")
        if result.score is not None:
            for key, rate in result.score.rates().items():
                self.accuracy[f"{cam}.{key}"] = rate
            for key, n in result.score.counts().items():
                self.shards.count(stream, key, n)
        if p.qa_figures and sink.count:
            self._figure(cam, sink)

    def _figure(self, cam: str, sink: FrameShardWriter) -> None:
        p = self.params
        n_frames = len(sink.written)
        picks = np.unique(np.linspace(0, n_frames - 1, min(p.qa_samples, n_frames)).round().astype(int))
        frames, times, rgb_idx = [], [], []
        cache: dict[int, np.ndarray] = {}
        self.shards.wait_for_writes()  # the shards read back below are written in the background
        for i in picks.tolist():
            t_ns, shard, member, rgb = sink.written[i]
            if shard not in cache:
                with np.load(self.shards.path / cam / BANK_STREAM / f"{shard_name(shard)}.npz") as d:
                    cache[shard] = d["frames"]
            frames.append(cache[shard][member])
            times.append(t_ns)
            rgb_idx.append(rgb)
        images: list[np.ndarray | None] = [None] * len(frames)
        if self.rgb_cam is not None:
            try:
                from stages.decode.api import DecodedVideo

                with DecodedVideo(self.decoded, self.rgb_cam) as video:
                    images = [video.frame(j) if 0 <= j < len(video) else None for j in rgb_idx]
            except (OctoError, OSError, ValueError) as err:
                self.shards.warn(f"{cam}: QA figure without RGB frames ({self.rgb_cam} unreadable: {err})")
        rel = f"{cam}.png"
        qa_figure(self.shards.add_file(QA_STREAM, rel), cam, frames, times, images, p.tau_ms,
                  p.preview_range)
        self.figures[f"{cam} bank"] = f"{QA_STREAM}/{rel}"


def run(params: EventsParams, inputs: StageInputs, out: Path) -> int:
    """Run the events stage into `out` (see the module docstring); returns the exit status."""
    check_params(params)
    STAGE.check_inputs(inputs)
    rig_dir = inputs["rig"]
    assert rig_dir is not None  # check_inputs refuses a missing required input
    rig = load_rig(Path(rig_dir))
    sync_api.open_synced(Path(str(inputs["synced"])))  # refuse an incomplete input before writing anything
    hashed = {k: Path(str(inputs[k])) for k in ("decoded", "synced", "rig")}
    manifest_params = to_jsonable(params) | {"truth": None if inputs.get("truth") is None else str(inputs["truth"])}
    with ShardWriter(out, STAGE.name, manifest_params, hashed) as shards:
        EventsRun(params, inputs, shards, rig).run()
        warnings = list(shards.warnings)
    for line in warnings:
        log.warning(line)
    return 1 if params.strict and warnings else 0
