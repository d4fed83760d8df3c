"""Streaming inference for the MAE encoders (the paper's appendix "Analysis of the computational cost of the
late-fusion MAE", paragraph "Streaming inference by caching spatial features").

Every 0.2 s step a robot receives the newest frame of each frame modality (RGB, events, LiDAR; (B, C, H, W) each)
and the newest IMU samples; the encoder's representation is that of the last T = 8 steps, a window as in training
with every tube visible (`models.masking.full_masks`).

IMU rule. The window's IMU (n = 16 chunks, 1.6 s) spans the T frame periods centred on the frames (`stages.windows`,
`models.modalities`): chunk k sits at t = (k + 0.5) T / n - 0.5, so chunks 2j and 2j + 1 (t = j - 0.25, j + 0.25)
are the 0.2 s centred on frame j. A step therefore takes the newest frames together with the n / T = 2 chunks
(2 x 40 = 80 samples, (B, 6, 80)) that cover [t_frame - 0.1 s, t_frame + 0.1 s): the samples of the period centred on
the new frame, oldest first. Sliding the window one step drops the oldest 2 chunks and frame, so the window is always
exactly the training layout. (The step thus waits 0.1 s after the newest frame for its IMU samples; a deployment
that cannot wait would have to shift the IMU grid by half a period, which the model was not trained with.)

What is cached (`StreamingEncoder`), per modality, in window order (oldest first):
* frame modalities: the spatial stage's output of each of the last T - 1 steps, (B, T - 1, tubes, dim). The front-end
  (a Conv2d per frame) and the spatial blocks (attention within one frame) see only the new frame, and their RoPE
  positions differ between the window slots only in t, which is the same for every token of a frame, so q . k and
  hence the features do not depend on the slot (exactly in real arithmetic; the rotation's rounding moves them by
  ~1e-7). The new frame is encoded at the newest slot t = T - 1 and reused at t = T - 2, ..., 0 later.
* the IMU: the front-end tokens of the last n - 2 = 14 chunks, (B, 14, dim). Its ConvAttn front-end
  (`models.front_ends.ImuEmbed`) splits the samples into chunks *before* its convolutions (zero padding at each
  chunk's edges) and pools each chunk alone, so a chunk's token depends on its own 40 samples only and can be
  cached; the IMU has no spatial stage (its temporal stage runs over all 16 chunks).
Each step then runs the temporal stage (along each tube, or over all of a modality's tokens with `full_attention`)
and the cross-modal stage over the whole window: attention couples every window token to the new ones, so those
cannot be cached.

Cost. Let F be the FLOPs of the full forward over a window, F_fe those of the front-ends (all modalities) and F_sp
those of the spatial stages. Per window each frame modality runs its front-end and spatial blocks on T frames and the
IMU its front-end on n chunks; a step runs them on 1 frame and n / T chunks, 1 / T of it (n / T = 2 chunks of 16 =
1/8). So a step costs exactly S = F - (T - 1) / T * (F_fe + F_sp) (`streaming_step_flops`; tested on the meta device).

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

from models.front_ends import ImuEmbed, PatchEmbed
from models.fusion_encoder import EncoderOutput, FusionEncoder
from models.mae import MaskedAutoencoder
from models.masking import full_masks
from models.modalities import ModalitySpec
from models.presets import Modality
from models.rope4d import gather_tables

Cache = dict[Modality, Tensor]


def _as_encoder(model: MaskedAutoencoder | FusionEncoder) -> FusionEncoder:
    return model.encoder if isinstance(model, MaskedAutoencoder) else model


def chunks_per_step(spec: ModalitySpec) -> int:
    """IMU chunks a step brings: n_chunks / T (paper and tiny presets: 16 / 8 = 2)."""
    if spec.tubes % spec.frames:
        raise ValueError(f"{spec.name}: {spec.tubes} chunks do not split evenly over {spec.frames} steps")
    return spec.tubes // spec.frames


def samples_per_step(spec: ModalitySpec) -> int:
    """IMU samples a step brings (paper: 2 chunks of 40 = 80)."""
    return chunks_per_step(spec) * spec.patch[1]


class StreamingCore(nn.Module):
    """The stateless parts of a streaming step, with the cache explicit (what `models.onnx_export` exports).

    `embed_step(frames, imu)` -> new features {frame modality: (B, tubes, dim) after the spatial stage, "imu":
    (B, n / T, dim) front-end tokens}; `encode_window(window)` runs the temporal and cross-modal stages on window
    features {frame modality: (B, T, tubes, dim), "imu": (B, n, dim)}; `forward(frames, imu, cache)` -> (output,
    new cache) does both, the cache as in `StreamingEncoder.cache` (module docstring). The modules are the
    encoder's own (shared, not copied); the computation mirrors `FusionEncoder.forward` under full masks.
    """

    def __init__(self, model: MaskedAutoencoder | FusionEncoder) -> None:
        super().__init__()
        self.encoder = _as_encoder(model)
        self.specs = self.encoder.specs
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

    def embed_chunks(self, spec: ModalitySpec, samples: Tensor) -> Tensor:
        """(B, channels, n / T * chunk) newest IMU samples -> (B, n / T, dim) front-end tokens, as ImuEmbed."""
        expected = (spec.input_hw[0], samples_per_step(spec))
        if tuple(samples.shape[1:]) != expected:
            raise ValueError(f"{spec.name}: expected the step's samples (B, {', '.join(map(str, expected))}), got "
                             f"{tuple(samples.shape)}")
        front = cast(ImuEmbed, self.encoder.front_ends[spec.name])
        b, c = samples.shape[0], chunks_per_step(spec)
        chunks = samples.unflatten(2, (c, spec.patch[1])).transpose(1, 2).flatten(0, 1)  # (B*c, channels, chunk)
        pooled = front.pool_norm(front.pool(front.convs(chunks).transpose(1, 2)))
        out: Tensor = front.proj(pooled).unflatten(0, (b, c))
        return out

    def embed_step(self, frames: dict[Modality, Tensor], imu: Tensor | None = None) -> dict[Modality, Tensor]:
        """The new step's features (class docstring); `imu` may be None only for models without an IMU."""
        new = {}
        for spec in self.specs:
            if spec.is_sequence:
                if imu is None:
                    raise ValueError("this model has an IMU: pass the step's IMU samples")
                new[spec.name] = self.embed_chunks(spec, imu)
            else:
                new[spec.name] = self.embed_frame(spec, frames[spec.name])
        return new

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

    def encode_window(self, window: dict[Modality, Tensor]) -> EncoderOutput:
        """Window features (class docstring) -> the encoder's output on that window, every tube visible."""
        parts = []
        for spec in self.specs:
            x = window[spec.name]
            parts.append(self._temporal(spec, x[:, None] if spec.is_sequence else x).flatten(1, 2))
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
        return {
            s.name: torch.cat((cache[s.name], new[s.name] if s.is_sequence else new[s.name][:, None]), dim=1)
            for s in self.specs
        }

    def cache_from_window(self, window: dict[Modality, Tensor]) -> Cache:
        """A window's features -> the cache for the next step (drops the oldest step)."""
        return {s.name: window[s.name][:, chunks_per_step(s) if s.is_sequence else 1:] for s in self.specs}

    def empty_cache(self, batch: int, device: torch.device | str = "cpu", dtype: torch.dtype = torch.float32) -> Cache:
        """A zero cache of the right shapes (export examples; not a valid history)."""
        cache = {}
        for s in self.specs:
            shape = (batch, s.tubes - chunks_per_step(s), self.dim) if s.is_sequence else \
                (batch, s.frames - 1, s.tubes, self.dim)
            cache[s.name] = torch.zeros(shape, device=device, dtype=dtype)
        return cache

    def forward(self, frames: dict[Modality, Tensor], imu: Tensor | None, cache: Cache) -> tuple[EncoderOutput, Cache]:
        """One steady-state step: (newest frames, the step's IMU samples, cache) -> (output, next cache)."""
        window = self.window_from_cache(cache, self.embed_step(frames, imu))
        return self.encode_window(window), self.cache_from_window(window)


class StreamingEncoder(nn.Module):
    """Late-fusion streaming: per-modality spatial features (and IMU chunk tokens) of the last T - 1 steps cached.

    `reset()` empties the cache; `step(frames, imu)` takes {frame modality: (B, C, H, W)} and the step's IMU samples
    (B, 6, 80) (module docstring) and returns the EncoderOutput of the last T steps, or None while fewer than T steps
    have been seen since the reset. `cache()` gives the explicit cache (None before T - 1 steps). Works for any
    `FusionEncoder`; with no spatial stage (early fusion) it caches only the front-ends.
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
        """The explicit cache {frame modality: (B, T - 1, tubes, dim), "imu": (B, n - n / T, dim)}, oldest first."""
        if not self._history or len(self._history) < self.core.frames - 1:  # T = 1 caches nothing
            return None
        return {
            s.name: torch.cat([h[s.name] for h in self._history], dim=1) if s.is_sequence
            else torch.stack([h[s.name] for h in self._history], dim=1)
            for s in self.specs
        }

    def step(self, frames: dict[Modality, Tensor], imu: Tensor | None = None) -> EncoderOutput | None:
        """Add one step; the encoder output of the last T steps once T have been seen, else None."""
        new = self.core.embed_step(frames, imu)
        if self._history and next(iter(self._history[0].values())).shape[0] != next(iter(new.values())).shape[0]:
            raise ValueError("the batch size changed between steps: call reset() first")
        out = None
        if len(self._history) == self.core.frames - 1:
            cache = self.cache()
            if cache is None:  # T = 1: the window is the new step alone
                window = {s.name: new[s.name] if s.is_sequence else new[s.name][:, None] for s in self.specs}
            else:
                window = self.core.window_from_cache(cache, new)
            out = self.core.encode_window(window)
        self._history.append(new)
        return out


class RecomputeEncoder(nn.Module):
    """The same `reset` / `step` API without a cache: buffers the raw inputs of the last T steps and runs the full
    forward over them every step (early fusion and the flat RGB models, or late fusion without the cache)."""

    def __init__(self, model: MaskedAutoencoder | FusionEncoder) -> None:
        super().__init__()
        self.encoder = _as_encoder(model)
        self.specs = self.encoder.specs
        self.frames = self.specs[0].frames
        self._history: deque[tuple[dict[Modality, Tensor], Tensor | None]] = deque(maxlen=self.frames)

    @property
    def steps_buffered(self) -> int:
        """Raw steps held (at most T)."""
        return len(self._history)

    def reset(self) -> None:
        """Forget every buffered step."""
        self._history.clear()

    def window_inputs(self) -> dict[Modality, Tensor] | None:
        """The buffered steps as full-forward inputs {frame modality: (B, T, C, H, W), "imu": (B, 6, n * chunk)}."""
        if len(self._history) < self.frames:
            return None
        inputs: dict[Modality, Tensor] = {}
        for spec in self.specs:
            if spec.is_sequence:
                inputs[spec.name] = torch.cat([imu for _, imu in self._history if imu is not None], dim=2)
            else:
                inputs[spec.name] = torch.stack([f[spec.name] for f, _ in self._history], dim=1)
        return inputs

    def step(self, frames: dict[Modality, Tensor], imu: Tensor | None = None) -> EncoderOutput | None:
        """Add one step's raw inputs; the full forward over the last T steps once T have been seen, else None."""
        for spec in self.specs:
            if spec.is_sequence:
                expected: tuple[int, ...] = (spec.input_hw[0], samples_per_step(spec))
                got = None if imu is None else tuple(imu.shape[1:])
            else:
                expected = (spec.in_channels, *spec.input_hw)
                got = tuple(frames[spec.name].shape[1:])
            if got != expected:
                raise ValueError(f"{spec.name}: expected (B, {', '.join(map(str, expected))}) a step, got {got}")
        self._history.append(({s.name: frames[s.name] for s in self.specs if not s.is_sequence}, imu))
        inputs = self.window_inputs()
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
    """One step's inputs, ({frame modality: (B, C, H, W)}, IMU (B, 6, 80) or None); random normal unless on meta."""
    def draw(shape: tuple[int, ...]) -> Tensor:
        if torch.device(device).type == "meta":
            return torch.zeros(shape, device="meta")
        return torch.randn(shape, generator=generator).to(device)

    frames = {s.name: draw((batch, s.in_channels, *s.input_hw)) for s in specs if not s.is_sequence}
    imu = next((draw((batch, s.input_hw[0], samples_per_step(s))) for s in specs if s.is_sequence), None)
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
    cross and total (total also counts what lies outside the four: nothing today, as the RMSNorms and RoPE count 0)."""
    meta = _meta_copy(model)
    inputs = {s.name: torch.zeros((batch, *s.input_shape), device="meta") for s in meta.specs}
    masks = {name: m.to("meta") for name, m in full_masks(meta.specs, batch).items()}
    with torch.no_grad(), FlopCounterMode(display=False) as counter:
        meta(inputs, masks)
    counts = counter.get_flop_counts()
    root = type(meta).__name__

    def part(name: str) -> int:  # a stack (called: a key of its own) or a ModuleDict (never called: its children)
        if f"{root}.{name}" in counts:
            return int(sum(counts[f"{root}.{name}"].values()))
        return int(sum(sum(counts.get(f"{root}.{name}.{s.name}", {}).values()) for s in meta.specs))

    out = {name: part(name) for name in ("front_ends", "spatial", "temporal", "cross")}
    out["total"] = int(counter.get_total_flops())
    return out
