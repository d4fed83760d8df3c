"""`octo embed` (`run`): one sequence streamed through a trained MAE encoder, step by step in time order.

Steps: the lattice of `stages.windows.steps` under the windows params the sequence's windows were made with (read
from its windows manifest, so the model sees what it was trained on). Each unbroken step's frames become model
inputs as in training (`stages.train_mae.api.TrainedMae.frame_input`); once T unbroken steps lead to a step, its
window's IMU is made by the windows stage's rule and the encoder gives the window's representation
(`models.streaming.streaming_encoder`: late fusion reuses the cached spatial features of the last T - 1 steps, the
other variants recompute). A broken step restarts the stream; a window whose IMU has a gap is skipped (counted
`imu_gap`) without a restart. Every step gets a row, embedded or with its reason (`layout`).

Batch 1 (a robot's stream); pooled rows are written `steps_per_shard` at a time (bounded memory). Same inputs and
params (`threads` included: `stages.embed.params`) give the same `steps` and `pooled` bytes whatever the host's
thread settings; `latency` is wall time.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from models.streaming import streaming_encoder
from models.training import select_device
from pipeline.config import from_mapping, to_jsonable
from pipeline.errors import OctoError
from pipeline.progress import progress
from pipeline.shards import ShardWriter
from pipeline.stage_contract import StageInputs
from stages.embed.layout import (
    LATENCY_SCHEMA,
    LATENCY_TABLE,
    POOLED_ARRAY,
    POOLED_STREAM,
    STAGE_NAME,
    STEPS_SCHEMA,
    STEPS_TABLE,
)
from stages.embed.params import EmbedParams, check_params
from stages.train_mae.api import TrainedMae, load_mae
from stages.windows.api import WindowsParams, geometry, open_windows, shard_dir, step_reader

FRAME_ARRAYS: dict[str, str] = {"rgb": "rgb", "events": "events", "lidar": "lidar_range_m"}


def windows_params(windows_dir: Path) -> WindowsParams:
    """The params the sequence's windows output was made with (its manifest)."""
    stored = open_windows(windows_dir).manifest["params"]
    params: WindowsParams = from_mapping(WindowsParams, stored, f"{windows_dir}/manifest.json: params")
    return params


def _check_fit(mae: TrainedMae, wp: WindowsParams, lidar_columns: np.ndarray, windows_dir: Path) -> None:
    frames = mae.config.modalities[0].frames
    if any(s.is_sequence for s in mae.config.modalities) and frames != wp.frames:
        raise OctoError(f"{mae.path}: a {frames}-step model with an IMU, but {windows_dir} was made with "
                        f"windows.frames = {wp.frames} (the IMU window spans the frames); embed with a matching model")
    stored = geometry(windows_dir)["lidar_columns"]
    if not np.array_equal(stored, lidar_columns):
        raise OctoError(f"{windows_dir}: its LiDAR crop differs from the one measured on the odometry output now "
                        "(the odometry changed since); rerun `octo windows` on the sequence (or `dvc repro`)")


class PooledShards:
    """Pooled rows collected and written `per_shard` at a time."""

    def __init__(self, writer: ShardWriter, per_shard: int) -> None:
        self.writer, self.per_shard = writer, per_shard
        self.rows: list[np.ndarray] = []
        self.shard = 0

    def add(self, pooled: np.ndarray) -> tuple[int, int]:
        """Queue one step's (M, dim) row; returns its (shard, index)."""
        self.rows.append(pooled)
        where = (self.shard, len(self.rows) - 1)
        if len(self.rows) == self.per_shard:
            self.flush()
        return where

    def flush(self) -> None:
        """Write the queued rows as the next shard."""
        if self.rows:
            path = self.writer.add_file(POOLED_STREAM, f"{shard_dir(self.shard)}/{POOLED_ARRAY}", kind="npy")
            np.save(path, np.stack(self.rows).astype(np.float32))
            self.rows, self.shard = [], self.shard + 1


def _pool(tokens: torch.Tensor, mae: TrainedMae) -> np.ndarray:
    """(1, N, dim) encoder output in window order -> (M, dim) float32, each modality's mean token."""
    offsets = mae.model.encoder.offsets
    rows = [tokens[0, offsets[s.name]:offsets[s.name] + s.tokens].mean(dim=0) for s in mae.config.modalities]
    return torch.stack(rows).float().cpu().numpy()


def run(params: EmbedParams, inputs: StageInputs, out: Path) -> int:
    """Run the stage (see the module docstring). Returns 0."""
    p = params
    check_params(p)
    if p.threads:
        torch.set_num_threads(p.threads)
    mae = load_mae(Path(inputs["checkpoint"]))  # type: ignore[arg-type]
    device = select_device(p.device, "embed")
    windows_dir = Path(inputs["windows"])  # type: ignore[arg-type]
    wp = windows_params(windows_dir)
    reader = step_reader(wp, inputs)
    _check_fit(mae, wp, reader.src.crop.columns, windows_dir)
    specs = mae.config.modalities
    frames_t = specs[0].frames
    has_imu = any(s.is_sequence for s in specs)
    stream = streaming_encoder(mae.model.to(device))
    plan = reader.plan
    sequence = out.resolve().parent.name
    inputs_used = {k: Path(v) for k, v in inputs.items() if v is not None}
    latencies: list[float] = []
    with ShardWriter(out, STAGE_NAME, to_jsonable(p), inputs_used) as writer, torch.inference_mode():
        steps, timing = writer.table(STEPS_TABLE, STEPS_SCHEMA), writer.table(LATENCY_TABLE, LATENCY_SCHEMA)
        pooled = PooledShards(writer, p.steps_per_shard)
        rows: list[dict[str, Any]] = []
        timed: list[tuple[int, float]] = []
        unbroken = 0
        for k in progress(range(len(plan)), desc="embed", unit="step"):
            row: dict[str, Any] = {"step": k, "scan": int(plan.scan[k]), "scan_t_ns": int(plan.scan_t_ns[k]),
                                   "rgb_frame": int(plan.rgb_frame[k]), "t_ns": int(plan.t_ns[k]),
                                   "event_frame": int(plan.event_index[k]), "window_start_t_ns": -1,
                                   "embedded": False, "reason": str(plan.broken[k]), "shard": -1, "index": -1}
            if row["reason"]:
                stream.reset()
                unbroken = 0
            else:
                unbroken += 1
                stored = reader.frames(k)
                frames = {s.name: mae.frame_input(s.name, stored[FRAME_ARRAYS[s.name]]).to(device)
                          for s in specs if not s.is_sequence}
                imu = None
                if unbroken < frames_t:
                    row["reason"] = "warming_up"
                else:
                    row["window_start_t_ns"] = int(plan.t_ns[k - frames_t + 1])
                    imu_window = reader.window_imu(k, frames_t)[1] if has_imu else None
                    if has_imu and imu_window is None:
                        row["reason"] = "imu_gap"
                    elif imu_window is not None:
                        imu = mae.imu_input(imu_window).to(device)
                started = time.perf_counter()
                encoded = stream.step(frames, imu)
                if device.type == "cuda":
                    torch.cuda.synchronize(device)
                elapsed_ms = (time.perf_counter() - started) * 1e3
                timed.append((k, elapsed_ms))
                if encoded is not None:
                    latencies.append(elapsed_ms)
                    row["embedded"] = True
                    row["shard"], row["index"] = pooled.add(_pool(encoded.tokens, mae))
            writer.count(STEPS_TABLE, row["reason"] or "embedded")
            rows.append(row)
            if len(rows) == p.steps_per_shard or k == len(plan) - 1:
                steps.append({key: [r[key] for r in rows] for key in STEPS_SCHEMA.names})
                timing.append({"step": [t[0] for t in timed], "latency_ms": [t[1] for t in timed]})
                rows, timed = [], []
        pooled.flush()
        reader.close()
        if not latencies:
            counts = writer.streams[STEPS_TABLE].counts
            raise OctoError(f"{windows_dir.parent}: no step could be embedded ({counts}); a step needs {frames_t} "
                            "unbroken 0.2 s steps before it (`stages.windows.steps`)")
        writer.set_info(STEPS_TABLE, sequence=sequence, variant=mae.variant, preset=mae.preset,
                        checkpoint_sha256=mae.sha256, modalities=[s.name for s in specs],
                        dim=mae.config.encoder.dim, window_steps=frames_t, step_scans=reader.rules.step_scans,
                        cached=type(stream).__name__)
        q = np.percentile(latencies, [50, 90])
        writer.set_info(LATENCY_TABLE, device=str(device), threads=torch.get_num_threads(), steps=len(latencies),
                        median_ms=float(q[0]), p90_ms=float(q[1]), what="embedded steps: the encoder step only")
    return 0
