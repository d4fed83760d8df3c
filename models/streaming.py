"""Streaming inference for the MAE encoders (the paper's appendix "Analysis of the computational cost of the
late-fusion MAE", paragraph "Streaming inference by caching spatial features").

Every 0.2 s step a robot receives the newest frame of each frame modality (RGB, events, LiDAR; (B, C, H, W) each)
and the newest IMU samples; the encoder's representation is that of the last T = 8 steps, a window as in training
with every tube visible (`models.masking.full_masks`).

IMU rule. The window's IMU input (n = 16 chunks of 40 samples, 1.6 s) is not a concatenation of per-step pieces: the
model's input has each window's own per-channel mean removed (`stages.windows.api.model_input`, as the tokenizers
and the MAE were trained), so every chunk's input, and hence its front-end token, depends on the whole window. A step
therefore takes the window's IMU input (B, 6, n * 40), made as in training, and runs the IMU front-end over all n
chunks; the IMU is not cached. (It is cheap: 16 tokens against hundreds per frame modality.)

What is cached (`StreamingEncoder`), per frame modality (RGB, events, LiDAR), in window order (oldest first): the
spatial stage's output of each of the last T - 1 steps, (B, T - 1, tubes, dim). The front-end (a Conv2d per frame)
and the spatial blocks (attention within one frame) see only the new frame, and their RoPE positions differ between
the window slots only in t, which is the same for every token of a frame, so q . k and hence the features do not
depend on the slot (exactly in real arithmetic; the rotation's rounding moves them by ~1e-7). The new frame is
encoded at the newest slot t = T - 1 and reused at t = T - 2, ..., 0 later. Each step then runs the IMU front-end,
the temporal stage (along each tube, or over all of a modality's tokens with `full_attention`) and the cross-modal
stage over the whole window: attention couples every window token to the new ones, so those cannot be cached.

Cost. Let F be the FLOPs of the full forward over a window and C those of the frame modalities' front-ends and
spatial stages (`stage_flops(...)["cacheable"]`). Per window each frame modality runs them on T frames; a step runs
them on 1, so a step costs exactly S = F - (T - 1) / T * C (`streaming_step_flops`; tested on the meta device).

Early fusion (and the flat RGB models) have no spatial stage: self-attention couples every token to the new ones
from the first block, so `RecomputeEncoder` offers the same `step` API and recomputes the full forward over its
buffered raw inputs (a deployment could still cache the patch embeds, about 1 % of the FLOPs; the paper's comparison
does not). `streaming_encoder(model)` picks the class by architecture.

Layout of the output: with every tube visible the packed layout of `models.fusion_encoder` is the window order, so
`window_index` and `packed_index` are both arange(N_window) and `valid` is all True.
"""

from __future__ import annotations

import copy
from collections import deque
from typing import cast

import torch
from torch import Tensor, nn
from torch.utils.flop_counter import FlopCounterMode

from models.front_ends import PatchEmbed
from models.fusion_encoder import EncoderOutput, FusionEncoder
from models.mae import MaskedAutoencoder
from models.masking import full_masks
from models.modalities import ModalitySpec
from models.presets import Modality
from models.rope4d import gather_tables

Cache = dict[Modality, Tensor]


def _as_encoder(model: MaskedAutoencoder | FusionEncoder) -> FusionEncoder:
    return model.encoder if isinstance(model, MaskedAutoencoder) else model


def _check_imu(spec: ModalitySpec, imu: Tensor | None) -> Tensor:
    """The window's IMU input, (B, channels, n * chunk) (a ValueError naming what was given otherwise)."""
    expected = spec.input_shape
    if imu is None or tuple(imu.shape[1:]) != tuple(expected):
        got = None if imu is None else tuple(imu.shape)
        raise ValueError(f"{spec.name}: expected the window's IMU input (B, {', '.join(map(str, expected))}) (module "
                         f"docstring, IMU rule), got {got}")
    return imu


class StreamingCore(nn.Module):
    """The stateless parts of a streaming step, with the cache explicit (what `models.onnx_export` exports).

    `embed_step(frames)` -> new features {frame modality: (B, tubes, dim) after the spatial stage};
    `encode_window(window, imu)` runs the IMU front-end on the window's IMU input (B, 6, n * chunk) and the temporal
    and cross-modal stages on window features {frame modality: (B, T, tubes, dim)}; `forward(frames, imu, cache)` ->
    (output, new cache) does both, the cache as in `StreamingEncoder.cache` (module docstring). The modules are the
    encoder's own (shared, not copied); the computation mirrors `FusionEncoder.forward` under full masks.
    """

    def __init__(self, model: MaskedAutoencoder | FusionEncoder) -> None:
        super().__init__()
        self.encoder = _as_encoder(model)
        self.specs = self.encoder.specs
        self.frame_specs = tuple(s for s in self.specs if not s.is_sequence)
        self.has_imu = len(self.frame_specs) < len(self.specs)
        self.frames = self.specs[0].frames
        self.dim = self.encoder.config.dim

    def _frame_index(self, spec: ModalitySpec, device: torch.device) -> Tensor:
        """(T, tubes) int64 window positions of a frame modality's tokens."""
        start = self.encoder.offsets[spec.name]
        return start + torch.arange(spec.tokens, device=device).view(spec.steps, spec.tubes)

    def _run(self, stack: nn.Module, x: Tensor, index: Tensor, valid: Tensor | None) -> Tensor:
        cos, sin = gather_tables(self.encoder.rope_cos, self.encoder.rope_sin, index)
        out: Tensor = stack(x, cos, sin, valid)[-1]
        return out

    def embed_frame(self, spec: ModalitySpec, frame: Tensor) -> Tensor:
        """(B, C, H, W) newest frame -> (B, tubes, dim): front-end, then the spatial stage at slot T - 1."""
        expected = (spec.in_channels, *spec.input_hw)
        if tuple(frame.shape[1:]) != expected:
            raise ValueError(f"{spec.name}: expected a frame (B, {', '.join(map(str, expected))}), got "
                             f"{tuple(frame.shape)}")
        front = cast(PatchEmbed, self.encoder.front_ends[spec.name])
        x = front.proj(frame).flatten(2).transpose(1, 2)  # as PatchEmbed.forward, one frame
        if spec.name in self.encoder.spatial:
            b = x.shape[0]
            index = self._frame_index(spec, x.device)[-1].expand(b, -1)
            valid = torch.ones(index.shape, dtype=torch.bool, device=x.device)
            x = self._run(self.encoder.spatial[spec.name], x, index, valid)
        return x

    def embed_step(self, frames: dict[Modality, Tensor]) -> dict[Modality, Tensor]:
        """The new step's features of every frame modality (class docstring)."""
        return {spec.name: self.embed_frame(spec, frames[spec.name]) for spec in self.frame_specs}

    def _temporal(self, spec: ModalitySpec, x: Tensor) -> Tensor:
        """Window features (B, steps, K, dim) -> the temporal stage's output, as FusionEncoder._modality."""
        if spec.name not in self.encoder.temporal:
            return x
        b, steps, k, _ = x.shape
        index = self._frame_index(spec, x.device).expand(b, -1, -1)  # (B, steps, tubes)
        valid = torch.ones(index.shape, dtype=torch.bool, device=x.device)
        stack = self.encoder.temporal[spec.name]
        if self.encoder.config.full_attention or spec.is_sequence:
            return self._run(stack, x.flatten(1, 2), index.flatten(1, 2), valid.flatten(1, 2)).unflatten(1, (steps, k))
        along = self._run(stack, x.transpose(1, 2).flatten(0, 1), index.transpose(1, 2).flatten(0, 1), None)
        return along.unflatten(0, (b, k)).transpose(1, 2) * valid[..., None].to(x.dtype)

    def encode_window(self, window: dict[Modality, Tensor], imu: Tensor | None = None) -> EncoderOutput:
        """Window features of the frame modalities and the window's IMU input (None only for a model without an
        IMU) -> the encoder's output on that window, every tube visible."""
        parts = []
        for spec in self.specs:
            if spec.is_sequence:
                x = self.encoder.front_ends[spec.name](_check_imu(spec, imu))  # (B, 1, n, dim)
            else:
                x = window[spec.name]
            parts.append(self._temporal(spec, x).flatten(1, 2))
        x = torch.cat(parts, dim=1)
        b, n = x.shape[:2]
        index = torch.arange(n, device=x.device).expand(b, -1)
        valid = torch.ones(index.shape, dtype=torch.bool, device=x.device)
        cos, sin = gather_tables(self.encoder.rope_cos, self.encoder.rope_sin, index)
        layers = self.encoder.cross(x, cos, sin, valid)
        enc = self.encoder
        return EncoderOutput(enc.norm(layers[-1]) * valid[..., None].to(x.dtype), layers[-1], layers, valid, index,
                             index)

    def window_from_cache(self, cache: Cache, new: dict[Modality, Tensor]) -> dict[Modality, Tensor]:
        """The cache (previous T - 1 steps) and the new step's features -> the window's features."""
        return {s.name: torch.cat((cache[s.name], new[s.name][:, None]), dim=1) for s in self.frame_specs}

    def cache_from_window(self, window: dict[Modality, Tensor]) -> Cache:
        """A window's features -> the cache for the next step (drops the oldest step)."""
        return {s.name: window[s.name][:, 1:] for s in self.frame_specs}

    def empty_cache(self, batch: int, device: torch.device | str = "cpu", dtype: torch.dtype = torch.float32) -> Cache:
        """A zero cache of the right shapes (export examples; not a valid history)."""
        return {s.name: torch.zeros((batch, s.frames - 1, s.tubes, self.dim), device=device, dtype=dtype)
                for s in self.frame_specs}

    def forward(self, frames: dict[Modality, Tensor], imu: Tensor | None, cache: Cache) -> tuple[EncoderOutput, Cache]:
        """One steady-state step: (newest frames, the window's IMU input, cache) -> (output, next cache)."""
        window = self.window_from_cache(cache, self.embed_step(frames))
        return self.encode_window(window, imu), self.cache_from_window(window)


class StreamingEncoder(nn.Module):
    """Late-fusion streaming: per frame modality, the spatial features of the last T - 1 steps cached.

    `reset()` empties the cache; `step(frames, imu)` takes {frame modality: (B, C, H, W)} and the window's IMU input
    (B, 6, n * chunk) (module docstring) and returns the EncoderOutput of the last T steps, or None while fewer than
    T steps have been seen since the reset, or when a model with an IMU is given none (the frames are still cached:
    a window whose IMU has a gap is skipped without restarting the stream).
    `cache()` gives the explicit cache (None before T - 1 steps). Works for any `FusionEncoder`; with no spatial
    stage (early fusion) it caches only the front-ends.
    """

    def __init__(self, model: MaskedAutoencoder | FusionEncoder) -> None:
        super().__init__()
        self.core = StreamingCore(model)
        self.specs = self.core.specs
        self._history: deque[dict[Modality, Tensor]] = deque(maxlen=self.core.frames - 1)

    @property
    def steps_buffered(self) -> int:
        """Steps held in the cache (at most T - 1)."""
        return len(self._history)

    def reset(self) -> None:
        """Forget every cached step (a new sequence, or a gap in the sensor streams)."""
        self._history.clear()

    def cache(self) -> Cache | None:
        """The explicit cache {frame modality: (B, T - 1, tubes, dim)}, oldest first (None before T - 1 steps)."""
        if not self._history or len(self._history) < self.core.frames - 1:  # T = 1 caches nothing
            return None
        return {s.name: torch.stack([h[s.name] for h in self._history], dim=1) for s in self.core.frame_specs}

    def step(self, frames: dict[Modality, Tensor], imu: Tensor | None = None) -> EncoderOutput | None:
        """Add one step; the encoder output of the last T steps once T have been seen, else None."""
        new = self.core.embed_step(frames)
        if self._history and next(iter(self._history[0].values())).shape[0] != next(iter(new.values())).shape[0]:
            raise ValueError("the batch size changed between steps: call reset() first")
        out = None
        if len(self._history) == self.core.frames - 1 and (imu is not None or not self.core.has_imu):
            cache = self.cache()
            if cache is None:  # T = 1: the window is the new step alone
                window = {name: f[:, None] for name, f in new.items()}
            else:
                window = self.core.window_from_cache(cache, new)
            out = self.core.encode_window(window, imu)
        self._history.append(new)
        return out


class RecomputeEncoder(nn.Module):
    """The same `reset` / `step` API without a cache: buffers the frames of the last T steps and runs the full
    forward over them (with the window's IMU input) every step (early fusion and the flat RGB models, or late fusion
    without the cache); None as `StreamingEncoder.step` gives it."""

    def __init__(self, model: MaskedAutoencoder | FusionEncoder) -> None:
        super().__init__()
        self.encoder = _as_encoder(model)
        self.specs = self.encoder.specs
        self.frames = self.specs[0].frames
        self._history: deque[dict[Modality, Tensor]] = deque(maxlen=self.frames)

    @property
    def steps_buffered(self) -> int:
        """Steps held (at most T)."""
        return len(self._history)

    def reset(self) -> None:
        """Forget every buffered step."""
        self._history.clear()

    def window_inputs(self, imu: Tensor | None) -> dict[Modality, Tensor] | None:
        """The buffered frames (B, T, C, H, W) per frame modality and the window's IMU input, as full-forward inputs;
        None while fewer than T steps are buffered, or without the IMU input of a model that has an IMU."""
        if len(self._history) < self.frames or (imu is None and any(s.is_sequence for s in self.specs)):
            return None
        inputs: dict[Modality, Tensor] = {}
        for spec in self.specs:
            if spec.is_sequence:
                inputs[spec.name] = _check_imu(spec, imu)
            else:
                inputs[spec.name] = torch.stack([f[spec.name] for f in self._history], dim=1)
        return inputs

    def step(self, frames: dict[Modality, Tensor], imu: Tensor | None = None) -> EncoderOutput | None:
        """Add one step's frames; the full forward over the last T steps once T have been seen, else None."""
        for spec in self.specs:
            expected = (spec.in_channels, *spec.input_hw)
            if not spec.is_sequence and tuple(frames[spec.name].shape[1:]) != expected:
                raise ValueError(f"{spec.name}: expected a frame (B, {', '.join(map(str, expected))}), got "
                                 f"{tuple(frames[spec.name].shape)}")
        self._history.append({s.name: frames[s.name] for s in self.specs if not s.is_sequence})
        inputs = self.window_inputs(imu)
        if inputs is None:
            return None
        batch = next(iter(inputs.values())).shape[0]
        out: EncoderOutput = self.encoder(inputs, full_masks(self.specs, batch, next(iter(inputs.values())).device))
        return out


def has_spatial_cache(model: MaskedAutoencoder | FusionEncoder) -> bool:
    """True when the encoder has per-frame spatial blocks worth caching (late fusion)."""
    return len(_as_encoder(model).spatial) > 0


def streaming_encoder(model: MaskedAutoencoder | FusionEncoder) -> StreamingEncoder | RecomputeEncoder:
    """The streaming wrapper of `model`: cached (`StreamingEncoder`) for late fusion, `RecomputeEncoder` otherwise."""
    return StreamingEncoder(model) if has_spatial_cache(model) else RecomputeEncoder(model)


def _meta_copy(model: MaskedAutoencoder | FusionEncoder) -> FusionEncoder:
    encoder = _as_encoder(model)
    return encoder if next(encoder.parameters()).is_meta else copy.deepcopy(encoder).to("meta")


def step_inputs(specs: tuple[ModalitySpec, ...], batch: int, device: torch.device | str = "cpu",
                generator: torch.Generator | None = None) -> tuple[dict[Modality, Tensor], Tensor | None]:
    """One step's inputs, ({frame modality: (B, C, H, W)}, the window's IMU input (B, 6, n * chunk) or None); random
    normal unless on meta."""
    def draw(shape: tuple[int, ...]) -> Tensor:
        if torch.device(device).type == "meta":
            return torch.zeros(shape, device="meta")
        return torch.randn(shape, generator=generator).to(device)

    frames = {s.name: draw((batch, s.in_channels, *s.input_hw)) for s in specs if not s.is_sequence}
    imu = next((draw((batch, *s.input_shape)) for s in specs if s.is_sequence), None)
    return frames, imu


def streaming_step_flops(model: MaskedAutoencoder | FusionEncoder, batch: int = 1) -> int:
    """FLOPs of one steady-state `StreamingCore` step over `batch` streams, counted on a meta-device copy."""
    core = StreamingCore(_meta_copy(model))
    frames, imu = step_inputs(core.specs, batch, "meta")
    cache = core.empty_cache(batch, "meta")
    with torch.no_grad(), FlopCounterMode(display=False) as counter:
        core(frames, imu, cache)
    return int(counter.get_total_flops())


def stage_flops(model: MaskedAutoencoder | FusionEncoder, batch: int = 1) -> dict[str, int]:
    """FLOPs of the full forward (every tube visible) by stage, on a meta-device copy: front_ends, spatial, temporal,
    cross and total (total also counts what lies outside the four: nothing today, as the RMSNorms and RoPE count 0);
    cacheable: the frame modalities' front-ends and spatial stages (what a streaming step runs on one frame only)."""
    meta = _meta_copy(model)
    inputs = {s.name: torch.zeros((batch, *s.input_shape), device="meta") for s in meta.specs}
    masks = {name: m.to("meta") for name, m in full_masks(meta.specs, batch).items()}
    with torch.no_grad(), FlopCounterMode(display=False) as counter:
        meta(inputs, masks)
    counts = counter.get_flop_counts()
    root = type(meta).__name__

    def part(name: str, specs: tuple[ModalitySpec, ...] = meta.specs) -> int:
        """A stack (called: a key of its own) or a ModuleDict (never called: its children, of `specs`)."""
        if f"{root}.{name}" in counts:
            return int(sum(counts[f"{root}.{name}"].values()))
        return int(sum(sum(counts.get(f"{root}.{name}.{s.name}", {}).values()) for s in specs))

    out = {name: part(name) for name in ("front_ends", "spatial", "temporal", "cross")}
    out["cacheable"] = part("front_ends", tuple(s for s in meta.specs if not s.is_sequence)) + out["spatial"]
    out["total"] = int(counter.get_total_flops())
    return out
