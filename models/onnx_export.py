"""ONNX export of the late-fusion streaming step (`models.streaming.StreamingCore`), the cache as explicit tensors.

An edge runtime (onnxruntime, TensorRT on a Jetson) keeps no Python state, so the exported graph is the pure
function (newest frames, the window's IMU input, cache) -> (representation, next cache):
* inputs, in this order: `frame_<m>` (B, C, H, W) per frame modality (table order: rgb, events, lidar), `imu`
  (B, 6, n * chunk) the window's IMU input when the model has an IMU (it is not cached: `models.streaming`, IMU
  rule), then `cache_<m>` per frame modality: (B, T - 1, tubes, dim) spatial features of the previous steps, oldest
  first;
* outputs: `tokens` (B, N_window, dim) (after the final RMSNorm, window order as every tube is visible), `layer_<i>`
  (B, N_window, dim) each cross-modal block's output (the last is `pre_norm`; DPT probes read them), then
  `next_cache_<m>`, the inputs' cache shapes: feed them back as `cache_<m>` next step.
The caller fills the cache during the first T - 1 steps of a sequence (e.g. with `StreamingEncoder.step` in torch,
or by running the step graph on them and discarding its representation until T steps were seen).

Exporters (torch 2.13, checked with onnx 1.24.0, onnxruntime 1.32.0, onnxscript 0.7.2):
* "dynamo" (the default of `torch.onnx.export` since torch 2.9; needs `onnxscript`): opset 18. At opset 23 it emits
  the ONNX Attention op, whose broadcast (B, 1, 1, N) boolean mask onnxruntime 1.32 rejects ("inconsistent
  q_sequence_length"), so 18 it is (TensorRT 10 parses opset 18).
* "torchscript" (`dynamo=False`, deprecated in torch and slated for removal; needs only `onnx`): opset 17, with a
  symbolic for aten::rms_norm (registered for the export only), which that exporter lacks below opset 23.
Both give the same graph semantics; static shapes (the batch fixed at export: TensorRT builds for fixed shapes).
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Literal

import torch
from torch import Tensor, nn

from models.fusion_encoder import FusionEncoder
from models.mae import MaskedAutoencoder
from models.streaming import StreamingCore, step_inputs

Exporter = Literal["dynamo", "torchscript"]
OPSETS: dict[Exporter, int] = {"dynamo": 18, "torchscript": 17}


def _rms_norm_symbolic(g, x, normalized_shape, weight, eps):  # type: ignore[no-untyped-def]
    """aten::rms_norm over the last dim (all `models.blocks.RMSNorm` uses) for opsets < 23, which lack
    RMSNormalization: x / sqrt(mean(x^2) + eps) * weight, in x's dtype (float32 here)."""
    from torch.onnx import symbolic_helper

    value = symbolic_helper._maybe_get_const(eps, "f")
    if symbolic_helper._is_value(value):
        raise NotImplementedError("rms_norm export needs a constant eps")
    mean_square = g.op("ReduceMean", g.op("Mul", x, x), axes_i=[-1], keepdims_i=1)
    denom = g.op("Sqrt", g.op("Add", mean_square, g.op("Constant", value_t=torch.tensor(value, dtype=torch.float32))))
    y = g.op("Div", x, denom)
    return y if symbolic_helper._is_none(weight) else g.op("Mul", y, weight)


class StreamingStepModule(nn.Module):
    """`StreamingCore.forward` on flat tensors in the order of `input_names` -> outputs in `output_names`."""

    def __init__(self, model: MaskedAutoencoder | FusionEncoder | StreamingCore) -> None:
        super().__init__()
        self.core = model if isinstance(model, StreamingCore) else StreamingCore(model)
        self.frame_names = [s.name for s in self.core.specs if not s.is_sequence]
        self.has_imu = any(s.is_sequence for s in self.core.specs)
        self.names = list(self.frame_names)  # the cached modalities

    @property
    def input_names(self) -> list[str]:
        return ([f"frame_{m}" for m in self.frame_names] + (["imu"] if self.has_imu else [])
                + [f"cache_{m}" for m in self.names])

    @property
    def output_names(self) -> list[str]:
        depth = len(self.core.encoder.cross.blocks)
        return ["tokens", *(f"layer_{i}" for i in range(depth)), *(f"next_cache_{m}" for m in self.names)]

    def example_inputs(self, batch: int = 1, generator: torch.Generator | None = None) -> tuple[Tensor, ...]:
        """Random frames and window IMU input, zero cache, on the core's device."""
        device = self.core.encoder.rope_cos.device
        frames, imu = step_inputs(self.core.specs, batch, device, generator)
        cache = self.core.empty_cache(batch, device)
        return (*(frames[m] for m in self.frame_names), *([imu] if imu is not None else []),
                *(cache[m] for m in self.names))

    def forward(self, *tensors: Tensor) -> tuple[Tensor, ...]:
        n_frames = len(self.frame_names)
        frames = dict(zip(self.frame_names, tensors[:n_frames]))
        imu = tensors[n_frames] if self.has_imu else None
        cache = dict(zip(self.names, tensors[n_frames + int(self.has_imu):]))
        out, next_cache = self.core(frames, imu, cache)  # type: ignore[arg-type]
        return (out.tokens, *out.layers, *(next_cache[m] for m in self.names))  # type: ignore[index]


def export_streaming_step(
    model: MaskedAutoencoder | FusionEncoder,
    path: str | Path,
    batch: int = 1,
    exporter: Exporter = "dynamo",
    opset: int | None = None,
) -> StreamingStepModule:
    """Write the streaming step of `model` (eval mode, fp32, its device) to `path` with `exporter` at `opset`
    (default `OPSETS[exporter]`); returns the exported module (its `input_names` / `output_names` name the graph's
    tensors, its `example_inputs(batch)` fit the graph)."""
    module = StreamingStepModule(model).eval()
    args = module.example_inputs(batch)
    opset = OPSETS[exporter] if opset is None else opset
    names = dict(input_names=module.input_names, output_names=module.output_names, opset_version=opset)
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the TorchScript exporter's deprecation and tracer (shape check) warnings
        if exporter == "dynamo":
            program = torch.onnx.export(module, args, dynamo=True, verbose=False, **names)  # type: ignore[arg-type]
            if program is None:
                raise RuntimeError("torch.onnx.export(dynamo=True) returned no program")
            program.save(str(path))
        elif exporter == "torchscript":
            torch.onnx.register_custom_op_symbolic("aten::rms_norm", _rms_norm_symbolic, opset)
            try:
                torch.onnx.export(module, args, str(path), dynamo=False, do_constant_folding=True,
                                  **names)  # type: ignore[arg-type]
            finally:
                torch.onnx.unregister_custom_op_symbolic("aten::rms_norm", opset)
        else:
            raise ValueError(f"unknown exporter {exporter!r}; known: {', '.join(OPSETS)}")
    return module
