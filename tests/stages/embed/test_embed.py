"""`octo embed` on the seed-11 mini sequence with a briefly trained tiny late-fusion MAE: every step gets a row; a
step whose window coincides with a stored training window has exactly the full encoder's representation of that
window's training inputs (so the step reader, the streaming cache and the IMU rule together give what the model was
trained on); the pinned thread count gives the same bytes whatever the host's setting; bad checkpoints are
refused by name."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from models.masking import full_masks
from pipeline.errors import OctoError
from stages.embed.api import (
    iter_embeddings,
    latency_table,
    modalities,
    open_embeddings,
    read_embeddings,
    steps_table,
)
from stages.embed.params import EmbedParams
from stages.embed.stage import run
from stages.train_mae.api import TrainedMae, load_mae
from stages.windows.api import FRAME_ARRAY, WindowDataset
from stages.windows.steps import BREAKS

ATOL = 1e-5
REASONS = {"", "warming_up", "imu_gap", *BREAKS}


@pytest.fixture(scope="module")
def embed_inputs(windows_seed11_run: Path, odo_seed11_run: Path, odo_seed11_synced: tuple[Path, Path],
                 odo_default_run: Path, events_seed11_run: Path, mae_seed11: Path) -> dict[str, Path]:
    decoded, synced = odo_seed11_synced
    return {"windows": windows_seed11_run, "odometry": odo_default_run, "synced": synced, "decoded": decoded,
            "events": events_seed11_run, "rig": odo_seed11_run / "rig", "checkpoint": mae_seed11}


@pytest.fixture(scope="module")
def embedded(embed_inputs: dict[str, Path], tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("embed") / "seed11" / "embeddings"
    assert run(replace(EmbedParams(), steps_per_shard=16), embed_inputs, out) == 0
    return out


def _pooled_full_forward(mae: TrainedMae, stored: dict[str, torch.Tensor]) -> np.ndarray:
    """The full encoder (every tube visible) on one stored window's training inputs, pooled per modality."""
    inputs = {}
    for spec in mae.config.modalities:
        array = stored[FRAME_ARRAY[spec.name]].numpy()
        inputs[spec.name] = mae.imu_input(array) if spec.is_sequence else \
            torch.cat([mae.frame_input(spec.name, f) for f in array])[None]
    with torch.inference_mode():
        tokens = mae.model.encoder(inputs, full_masks(mae.config.modalities, 1)).tokens
    offsets = mae.model.encoder.offsets
    return np.stack([tokens[0, offsets[s.name]:offsets[s.name] + s.tokens].mean(0).numpy()
                     for s in mae.config.modalities])


def test_every_step_has_a_row_and_the_read_api_agrees(embedded: Path) -> None:
    table = steps_table(embedded).to_pydict()
    steps = len(table["step"])
    assert table["step"] == list(range(steps)) and steps >= 60  # 15 s at 0.2 s
    reasons = table["reason"]
    assert set(reasons) <= REASONS
    unbroken = [i for i, r in enumerate(reasons) if r not in BREAKS]
    assert all(np.diff(np.asarray(table["t_ns"])[unbroken]) > 0)
    embedded_steps = [i for i, e in enumerate(table["embedded"]) if e]
    assert len(embedded_steps) >= len(unbroken) - 10 >= 40
    assert all(reasons[i] == "" for i in embedded_steps)
    first = unbroken[0]  # the recording's first scans may have no RGB frame yet
    assert reasons[first:first + 7] == ["warming_up"] * 7 and table["embedded"][first + 7]
    t_ns, pooled = read_embeddings(embedded)
    dim = int(open_embeddings(embedded).streams["steps"]["info"]["dim"])
    assert pooled.shape == (len(embedded_steps), 4, dim) and pooled.dtype == np.float32
    assert np.array_equal(t_ns, np.asarray(table["t_ns"])[embedded_steps])
    assert np.isfinite(pooled).all()
    parts = list(iter_embeddings(embedded))
    assert len(parts) == -(-len(embedded_steps) // 16)
    assert np.array_equal(np.concatenate([p[1] for p in parts]), pooled)
    assert modalities(embedded) == ["rgb", "events", "lidar", "imu"]
    latency = latency_table(embedded).to_pydict()
    assert len(latency["step"]) == sum(r not in BREAKS for r in table["reason"])
    assert all(ms > 0 for ms in latency["latency_ms"])


def test_a_step_equals_the_full_encoder_on_the_coinciding_training_window(embedded: Path,
                                                                         embed_inputs: dict[str, Path]) -> None:
    mae = load_mae(embed_inputs["checkpoint"])
    table = steps_table(embedded).to_pydict()
    step_of_scan = {s: i for i, s in enumerate(table["scan"])}
    _, pooled = read_embeddings(embedded)
    row_of_step = {s: r for r, s in enumerate(i for i, e in enumerate(table["embedded"]) if e)}
    windows = WindowDataset([embed_inputs["windows"]], ["train", "val", "test"])
    checked = 0
    for i, row in enumerate(windows.rows):
        last = step_of_scan.get(row["scan"][-1])
        if last is None or table["scan"][last - 7:last + 1] != row["scan"] or last not in row_of_step:
            continue  # the window lies on the other phase of the scan lattice
        assert table["window_start_t_ns"][last] == row["slot_t_ns"][0]
        want = _pooled_full_forward(mae, windows[i])
        np.testing.assert_allclose(pooled[row_of_step[last]], want, atol=ATOL, rtol=0)
        checked += 1
    assert checked >= 3, f"only {checked} windows on the step lattice"


def test_the_bytes_do_not_depend_on_the_host_threads(embedded: Path, embed_inputs: dict[str, Path],
                                                     tmp_path: Path) -> None:
    """The pinned `threads` (1) gives the same bytes whatever the process's thread setting was; 2 threads give
    values within 1e-5 (the last bits of the matrix products move)."""
    torch.set_num_threads(2)
    again = tmp_path / "again" / "seed11" / "embeddings"
    assert run(replace(EmbedParams(), steps_per_shard=16), embed_inputs, again) == 0
    two = tmp_path / "two" / "seed11" / "embeddings"
    assert run(replace(EmbedParams(), threads=2, steps_per_shard=16), embed_inputs, two) == 0
    torch.set_num_threads(1)
    for out in (again, two):
        assert steps_table(out).equals(steps_table(embedded))
    for a, b, c in zip(iter_embeddings(again), iter_embeddings(embedded), iter_embeddings(two), strict=True):
        assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
        np.testing.assert_allclose(c[1], b[1], atol=ATOL, rtol=0)


def test_a_bad_checkpoint_is_refused_by_name(embed_inputs: dict[str, Path], tmp_path: Path) -> None:
    bad = tmp_path / "mae.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(OctoError, match=r"mae\.pt: not a train_mae checkpoint"):
        run(EmbedParams(threads=1), {**embed_inputs, "checkpoint": bad}, tmp_path / "s" / "embeddings")
    checkpoint = torch.load(embed_inputs["checkpoint"] / "model" / "mae.pt", weights_only=False)
    checkpoint["config"]["encoder"]["dim"] += 8
    torch.save(checkpoint, bad)
    with pytest.raises(OctoError, match=r"architecture .* differs"):
        load_mae(bad)
    assert not (tmp_path / "s" / "embeddings").exists()


def test_the_onnx_step_equals_torch_on_held_out_windows(embed_inputs: dict[str, Path], tmp_path: Path) -> None:
    """The exported streaming step of the trained model, run by onnxruntime with the cache filled from a held-out
    (val/test) window's first 7 frames, gives the full encoder's output on that window within 1e-4."""
    pytest.importorskip("onnxscript")
    ort = pytest.importorskip("onnxruntime")
    from models.onnx_export import export_streaming_step
    from models.streaming import StreamingEncoder

    mae = load_mae(embed_inputs["checkpoint"])
    module = export_streaming_step(mae.model, tmp_path / "step.onnx")
    options = ort.SessionOptions()
    options.intra_op_num_threads = 1
    session = ort.InferenceSession(str(tmp_path / "step.onnx"), options, providers=["CPUExecutionProvider"])
    windows = WindowDataset([embed_inputs["windows"]], ["val", "test"])
    frame_specs = [s for s in mae.config.modalities if not s.is_sequence]
    assert len(windows) >= 2
    for i in range(2):
        stored = windows[i]
        frames = {s.name: torch.cat([mae.frame_input(s.name, f) for f in stored[FRAME_ARRAY[s.name]].numpy()])
                  for s in frame_specs}
        imu = mae.imu_input(stored["imu"].numpy())
        stream = StreamingEncoder(mae.model)
        with torch.inference_mode():
            for t in range(7):
                stream.step({m: x[t:t + 1] for m, x in frames.items()})
            cache = stream.cache()
            want = mae.model.encoder({**{m: x[None] for m, x in frames.items()}, "imu": imu},
                                     full_masks(mae.config.modalities, 1)).tokens
        assert cache is not None
        feed = {f"frame_{m}": x[7:8].numpy() for m, x in frames.items()} | {"imu": imu.numpy()}
        feed |= {f"cache_{m}": c.numpy() for m, c in cache.items()}
        out = dict(zip(module.output_names, session.run(None, feed)))
        torch.testing.assert_close(torch.from_numpy(out["tokens"]), want, atol=1e-4, rtol=0)
