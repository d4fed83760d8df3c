"""`octo simulate` (`run`): write a rig recording (ROS 2 MCAP bag), its rig bundle and its truth into one directory.

Output (one atomic shard directory, `_manifest.json` last):
- `bag/`   rosbag2 directory (metadata.yaml + zstd-chunked .mcap) with the rig's topics and message types;
- `rig/`   the rig bundle the pipeline reads (`rig.yaml`, Ouster metadata JSON, DBC, camera calibration);
- `truth/` trajectory, clock maps, pulses, per-sensor truth tables and arrays; `truth/README.md` describes them.

`camera_pixels=False` (`--no-camera-pixels`) renders the world for the LiDAR only: the cameras publish their
timing and metadata topics as in the `sync` preset (`stages.simulate.presets`).

The recording is generated in windows of `preset.chunk_s` main-clock seconds, so memory is bounded whatever the
duration; messages are written in record-time order (`Recorder`). The Teensy firmware model runs the coded-PPS
protocol given to `simulate` (`schemas.rig.PpsProtocol`, default the firmware's), and `rig/rig.yaml` records it.

`run(params, inputs, out)` is the stage entry point (`pipeline.stage_contract`): bad parameters (unknown preset
or fault, a duration too short for the drive or for a fault) are `ConfigError`s naming the field, raised before
anything is written. `simulate(preset, seed, faults, out_dir)` is the simulator itself.
"""

from __future__ import annotations

import json
import logging
import os
from dataclasses import asdict
from pathlib import Path

import numpy as np

from pipeline.bags import BagWriter
from pipeline.errors import ConfigError
from pipeline.progress import progress
from pipeline.shards import ShardWriter
from pipeline.stage_contract import StageInputs
from schemas.messages import rig_typestore
from schemas.rig import PpsProtocol
from schemas.units import NS_PER_S
from stages.simulate import truth as truth_files
from stages.simulate.clocks import DEFAULT_CLOCKS, ClockParams, DeviceClock
from stages.simulate.context import SimContext
from stages.simulate.depth_truth import DepthTruthWriter
from stages.simulate.faults import FaultPlan, parse_faults
from stages.simulate.messages import MessageFactory
from stages.simulate.params import SimulateParams
from stages.simulate.presets import PRESETS, Preset, get_preset
from stages.simulate.recorder import Recorder
from stages.simulate.rig_bundle import write_rig_bundle
from stages.simulate.scene import Scene
from stages.simulate.sensors.event_camera import EventCameraPublisher
from stages.simulate.sensors.flir import FlirPublisher
from stages.simulate.sensors.gnss_can import CanPublisher, GnssPublisher
from stages.simulate.sensors.ouster import OusterPublisher
from stages.simulate.sensors.vectornav import VectorNavPublisher
from stages.simulate.teensy import DEFAULT_PROTOCOL, check_protocol, teensy_edges
from stages.simulate.trajectory import Trajectory

log = logging.getLogger(__name__)
EVENT_SENSOR_TIME_AT_START_NS = 10_000_000_000  # the event cameras started streaming ~10 s before recording
FLUSH_LAG_NS = 500_000_000  # > the largest host latency: messages older than this are final


def _clocks(preset: Preset, seed: int, t_start_ns: int, t_end_ns: int) -> dict[str, DeviceClock]:
    names = ["imu", "lidar", "host"] + [c.name for c in preset.rgb_cameras] + [c.name for c in preset.event_cameras]
    clocks = {}
    for i, name in enumerate(names):
        params = DEFAULT_CLOCKS[name]
        rng = np.random.default_rng([seed, 1000 + i])
        skew = float(np.clip(params.skew_ppm + rng.normal(0.0, 5.0), -95.0, 95.0))  # seed-dependent clocks
        offset = params.offset_ns + int(rng.integers(0, NS_PER_S))
        if name.startswith("event_camera"):
            offset = EVENT_SENSOR_TIME_AT_START_NS + int(rng.integers(0, NS_PER_S)) - t_start_ns
        clocks[name] = DeviceClock(ClockParams(offset, skew, params.drift_ppm_per_sqrt_s, params.jitter_ns),
                                   seed=seed * 7919 + i, t_start_ns=t_start_ns - 2 * NS_PER_S,
                                   t_end_ns=t_end_ns + 2 * NS_PER_S)
    return clocks


def _truncate_last_chunk(mcap_path: Path) -> dict[str, int]:
    """Cut the MCAP file in the middle of its last chunk (the `truncated_final_chunk` fault)."""
    from mcap.reader import make_reader

    with mcap_path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.chunk_indexes
    last = summary.chunk_indexes[-1]
    cut = last.chunk_start_offset + last.chunk_length // 2
    os.truncate(mcap_path, cut)
    return {"cut_at_byte": cut, "chunk_start_offset": last.chunk_start_offset,
            "lost_from_log_time_ns": last.message_start_time}


def resolve_params(params: SimulateParams) -> tuple[Preset, tuple[str, ...]]:
    """The preset (with the duration) and fault names of `params`; ConfigError naming the field when invalid."""
    where = "simulate"
    if params.preset not in PRESETS:
        raise ConfigError(f"{where}: preset {params.preset!r} is not one of {sorted(PRESETS)}")
    if isinstance(params.seed, bool) or not isinstance(params.seed, int) or params.seed < 0:
        raise ConfigError(f"{where}: seed {params.seed!r} must be an integer >= 0")
    if params.duration_s is not None and not np.isfinite(params.duration_s):
        raise ConfigError(f"{where}: duration_s {params.duration_s!r} (--duration) must be a finite number of seconds")
    if not isinstance(params.camera_pixels, bool):
        raise ConfigError(f"{where}: camera_pixels {params.camera_pixels!r} (--camera-pixels) must be true or false")
    try:
        preset = get_preset(params.preset, params.duration_s).with_camera_pixels(params.camera_pixels)
    except ValueError as err:
        raise ConfigError(f"{where}: {err}") from None
    try:
        faults = parse_faults(params.faults)
    except ValueError as err:
        raise ConfigError(f"{where}: faults {params.faults!r}: {err}") from None
    return preset, faults


def run(params: SimulateParams, inputs: StageInputs, out: Path) -> int:
    """The stage entry point: simulate `params` into `out` (no inputs); 0 on success.

    Raises ConfigError (before writing anything) for an unknown preset or fault, a duration too short for the
    drive model, or faults that do not fit the recording.
    """
    preset, faults = resolve_params(params)
    counts = simulate(preset, params.seed, faults, Path(out))
    log.info("wrote %s: %d messages on %d topics", out, sum(counts.values()), len(counts))
    return 0


def simulate(preset: Preset, seed: int, faults: tuple[str, ...], out_dir: Path,
             protocol: PpsProtocol = DEFAULT_PROTOCOL) -> dict[str, int]:
    """Run the simulator; returns the per-topic message counts written to the bag.

    protocol: the coded-PPS protocol the Teensy model runs and `rig.yaml` records (default `PpsProtocol()`,
    the firmware's); one the firmware could not emit is a ConfigError.
    """
    try:
        check_protocol(protocol)
    except ValueError as err:
        raise ConfigError(f"simulate: {err}") from None
    t_start_ns = int(round(preset.start_main_s * NS_PER_S))
    t_end_ns = t_start_ns + int(round(preset.duration_s * NS_PER_S))
    plan = FaultPlan(faults, t_start_ns, t_end_ns, np.random.default_rng([seed, 99]))
    edges = teensy_edges(t_start_ns, t_end_ns, missed_seconds=plan.missed_seconds(protocol.block_s),
                         spurious_edges_ns=plan.spurious_rises_ns(), protocol=protocol)
    trajectory = Trajectory(seed, preset.duration_s, t0_ns=t_start_ns)
    clocks = _clocks(preset, seed, t_start_ns, t_end_ns)
    store = rig_typestore()
    params = {"preset": asdict(preset), "seed": seed, "faults": list(faults), "pps": asdict(protocol)}
    with ShardWriter(out_dir, "simulate", params) as shards:
        with BagWriter(shards.path / "bag", store) as bag:
            recorder = Recorder(bag)
            ctx = SimContext(preset, seed, t_start_ns, t_end_ns, trajectory, edges, clocks, recorder, shards, plan,
                             protocol)
            msgs = MessageFactory(store)
            scene = Scene.build(ctx) if preset.render else None
            camera_scene = scene if preset.render_cameras else None  # None: timing and metadata topics only
            publishers: list = [VectorNavPublisher(ctx, msgs)]
            flirs = [FlirPublisher(ctx, msgs, spec, camera_scene)
                     for spec in preset.rgb_cameras]
            publishers += flirs
            publishers += [EventCameraPublisher(ctx, msgs, spec, camera_scene,
                                                corrupt=("evt3_time_high_corruption" in plan and i == 0))
                           for i, spec in enumerate(preset.event_cameras)]
            ouster = OusterPublisher(ctx, msgs, scene)
            publishers += [ouster, GnssPublisher(ctx, msgs), CanPublisher(ctx, msgs)]
            depth_truth = (DepthTruthWriter(ctx, camera_scene)
                           if camera_scene is not None and preset.writes_depth_truth else None)
            if depth_truth is not None:
                publishers.append(depth_truth)
            chunk_ns = int(round(preset.chunk_s * NS_PER_S))
            chunks = range(t_start_ns, t_end_ns, chunk_ns)
            for t0 in progress(chunks, total=len(chunks), desc=f"simulate {preset.name}", unit="chunk"):
                t1 = min(t0 + chunk_ns, t_end_ns)
                for pub in publishers:
                    pub.publish(t0, t1)
                recorder.flush(int(ctx.host.to_device(np.array([t1 - FLUSH_LAG_NS]))[0]))
                log.info("simulated %.1f / %.1f s", (t1 - t_start_ns) * 1e-9, preset.duration_s)
            for flir in flirs:
                flir.finish()
            if depth_truth is not None:
                depth_truth.finish()
            recorder.flush()
            counts = dict(sorted(recorder.counts.items()))
        if "truncated_final_chunk" in plan:
            plan.note("truncated_final_chunk", **_truncate_last_chunk(bag.mcap_path))
        write_rig_bundle(shards, ctx, ouster.metadata_json, scene)
        truth_files.write_truth(shards, ctx, scene)
        (shards.path / "truth" / "faults.json").write_text(json.dumps(plan.applied, indent=2, sort_keys=True))
        shards.add_file("truth", "faults.json")
        for topic, n in counts.items():
            shards.count("bag", topic, n)
        shards.set_info("bag", preset=preset.name, seed=seed, faults=list(faults), t_start_ns=t_start_ns,
                        t_end_ns=t_end_ns, camera_pixels=preset.render_cameras)
    return counts
