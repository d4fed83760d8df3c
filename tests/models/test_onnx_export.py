"""ONNX export of the late-fusion streaming step (`models.onnx_export`), tiny preset: onnxruntime runs the graph
with the cache as explicit inputs / outputs and matches torch within 1e-4, fed its own next cache over a sequence.
Skipped where onnx / onnxruntime (and, for the dynamo exporter, onnxscript) are not installed."""

from pathlib import Path

import pytest
import torch

from models.mae import MaskedAutoencoder
from models.mae_presets import mae_preset
from models.onnx_export import export_streaming_step
from models.streaming import StreamingEncoder, step_inputs

pytest.importorskip("onnx")
ort = pytest.importorskip("onnxruntime")

ATOL = 1e-4


@pytest.mark.parametrize("exporter", ["dynamo", "torchscript"])
def test_streaming_step_matches_torch(exporter: str, tmp_path: Path) -> None:
    if exporter == "dynamo":
        pytest.importorskip("onnxscript")
    torch.manual_seed(0)
    model = MaskedAutoencoder(mae_preset("late_fusion", "tiny")).eval()
    path = tmp_path / "step.onnx"
    module = export_streaming_step(model, path, batch=1, exporter=exporter)  # type: ignore[arg-type]
    options = ort.SessionOptions()
    options.intra_op_num_threads = 1
    session = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
    assert [i.name for i in session.get_inputs()] == module.input_names
    assert [o.name for o in session.get_outputs()] == module.output_names

    g = torch.Generator().manual_seed(1)
    seq = [step_inputs(model.specs, 1, generator=g) for _ in range(10)]
    stream = StreamingEncoder(model)
    names = [s.name for s in model.specs if not s.is_sequence]
    depth = len(model.encoder.cross.blocks)
    with torch.inference_mode():
        for frames, imu in seq[:7]:
            stream.step(frames, imu)
        cache = stream.cache()
        assert cache is not None
        ort_cache = {m: cache[m].numpy() for m in names}
        for frames, imu in seq[7:]:
            want = stream.step(frames, imu)
            assert want is not None
            feed = {f"frame_{m}": frames[m].numpy() for m in frames} | {"imu": imu.numpy()}  # type: ignore[union-attr]
            feed |= {f"cache_{m}": ort_cache[m] for m in names}
            out = dict(zip(module.output_names, session.run(None, feed)))
            torch.testing.assert_close(torch.from_numpy(out["tokens"]), want.tokens, atol=ATOL, rtol=0)
            for i in range(depth):
                torch.testing.assert_close(torch.from_numpy(out[f"layer_{i}"]), want.layers[i], atol=ATOL, rtol=0)
            after = stream.cache()
            assert after is not None
            for m in names:
                torch.testing.assert_close(torch.from_numpy(out[f"next_cache_{m}"]), after[m], atol=ATOL, rtol=0)
            ort_cache = {m: out[f"next_cache_{m}"] for m in names}  # the graph's own cache, fed back
