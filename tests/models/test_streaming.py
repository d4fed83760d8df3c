"""Streaming inference (`models.streaming`) on the tiny preset: the cached late-fusion step equals the full forward
on the same window (one window, and every sliding window of a longer sequence), through the stateful API and the
explicit-cache core; the IMU rule (the window's own input every step, not cached); the recompute wrapper for early
fusion; and the exact meta-device FLOP relation of a step, S = F - (T - 1) / T * (frame front-ends + spatial), with
late/early < 1 at paper size."""

import pytest
import torch

from models.fusion_encoder import EncoderOutput, FusionEncoder
from models.mae import MaskedAutoencoder
from models.mae_cost import encoder_flops
from models.mae_presets import mae_preset
from models.masking import full_masks
from models.modalities import ModalitySpec
from models.streaming import (
    RecomputeEncoder,
    StreamingCore,
    StreamingEncoder,
    stage_flops,
    step_inputs,
    streaming_encoder,
    streaming_step_flops,
)

ATOL = 1e-5


def _model(architecture: str = "late_fusion", **kw: object) -> MaskedAutoencoder:
    torch.manual_seed(0)
    return MaskedAutoencoder(mae_preset(architecture, "tiny", **kw)).eval()  # type: ignore[arg-type]


def _sequence(specs: tuple[ModalitySpec, ...], steps: int, batch: int = 2, seed: int = 1) -> list:
    g = torch.Generator().manual_seed(seed)
    return [step_inputs(specs, batch, generator=g) for _ in range(steps)]


def _window_inputs(specs: tuple[ModalitySpec, ...], seq: list, last: int) -> dict:
    """Full-forward inputs of the window ending at step `last`: frames stacked, the last step's window IMU input."""
    t = specs[0].frames
    steps = seq[last - t + 1:last + 1]
    inputs = {s.name: torch.stack([f[s.name] for f, _ in steps], dim=1) for s in specs if not s.is_sequence}
    if any(s.is_sequence for s in specs):
        inputs["imu"] = steps[-1][1]
    return inputs


def _full(encoder: FusionEncoder, inputs: dict) -> EncoderOutput:
    batch = next(iter(inputs.values())).shape[0]
    out: EncoderOutput = encoder(inputs, full_masks(encoder.specs, batch))
    return out


def _assert_same(got: EncoderOutput, want: EncoderOutput) -> None:
    torch.testing.assert_close(got.tokens, want.tokens, atol=ATOL, rtol=0)
    torch.testing.assert_close(got.pre_norm, want.pre_norm, atol=ATOL, rtol=0)
    assert len(got.layers) == len(want.layers)
    for a, b in zip(got.layers, want.layers):
        torch.testing.assert_close(a, b, atol=ATOL, rtol=0)
    assert torch.equal(got.valid, want.valid) and bool(got.valid.all())
    assert torch.equal(got.window_index, want.window_index)
    assert torch.equal(got.packed_index, want.packed_index)


@pytest.mark.parametrize("variant", [{}, {"full_attention": True}, {"frames": 4}])
def test_one_window_equals_full_forward(variant: dict) -> None:
    model = _model(**variant)
    stream = StreamingEncoder(model)
    specs = model.specs
    t = specs[0].frames
    seq = _sequence(specs, t)
    with torch.inference_mode():
        outs = [stream.step(f, imu) for f, imu in seq]
        want = _full(model.encoder, _window_inputs(specs, seq, t - 1))
    assert all(o is None for o in outs[:-1])
    assert outs[-1] is not None
    _assert_same(outs[-1], want)


def test_sliding_windows_equal_recompute() -> None:
    """12 steps streamed: each output equals the full forward on its 8-step window computed from scratch; the
    explicit-cache core gives the same output and next cache as the stateful wrapper."""
    model = _model()
    specs, encoder = model.specs, model.encoder
    stream, core = StreamingEncoder(model), StreamingCore(model)
    seq = _sequence(specs, 12)
    checked = 0
    with torch.inference_mode():
        for i, (frames, imu) in enumerate(seq):
            cache = stream.cache()
            out = stream.step(frames, imu)
            if i < 7:
                assert out is None and stream.steps_buffered == i + 1
                continue
            assert out is not None and cache is not None
            _assert_same(out, _full(encoder, _window_inputs(specs, seq, i)))
            explicit, next_cache = core(frames, imu, cache)
            torch.testing.assert_close(explicit.tokens, out.tokens, atol=0, rtol=0)
            after = stream.cache()
            assert after is not None
            for name in after:
                torch.testing.assert_close(next_cache[name], after[name], atol=0, rtol=0)
            checked += 1
    assert checked == 5


def test_cache_shapes_and_reset() -> None:
    model = _model()
    stream = StreamingEncoder(model)
    seq = _sequence(model.specs, 9, batch=1)
    with torch.inference_mode():
        for frames, imu in seq[:7]:
            assert stream.step(frames, imu) is None
        cache = stream.cache()
        assert cache is not None
        dim = model.config.encoder.dim
        assert {m: tuple(c.shape) for m, c in cache.items()} == {
            "rgb": (1, 7, 16, dim), "events": (1, 7, 16, dim), "lidar": (1, 7, 128, dim)}
        assert stream.step(*seq[7]) is not None
        stream.reset()
        assert stream.cache() is None and stream.steps_buffered == 0
        assert stream.step(*seq[8]) is None
        with pytest.raises(ValueError, match="batch size"):
            stream.step(*_sequence(model.specs, 1, batch=2)[0])


def test_imu_is_the_window_input() -> None:
    """The IMU enters each step as the window's own input (B, 6, 640): its per-window mean removal
    (`stages.windows.api.model_input`) makes every chunk depend on the whole window, so it is not cached. A step that
    returns an output needs it (without it the step is cached, not encoded: an IMU gap skips a window, not the
    stream); another window's IMU changes the output."""
    model = _model()
    imu = next(s for s in model.specs if s.is_sequence)
    seq = _sequence(model.specs, 8, batch=1)
    assert all(tuple(i.shape) == (1, *imu.input_shape) == (1, 6, 640) for _, i in seq)
    stream = StreamingEncoder(model)
    with torch.inference_mode():
        for frames, _ in seq[:7]:
            assert stream.step(frames, None) is None
        with pytest.raises(ValueError, match="window's IMU input"):
            StreamingCore(model)(seq[7][0], seq[7][1][..., :80], stream.cache())  # type: ignore[arg-type]
        assert stream.step(seq[7][0], None) is None and stream.steps_buffered == 7
        for wrapper in (stream, RecomputeEncoder(model)):
            wrapper.reset()
            for frames, _ in seq[:7]:
                wrapper.step(frames, None)
            assert wrapper.step(seq[7][0], None) is None
        stream.reset()
        for frames, _ in seq[:7]:
            stream.step(frames, None)
        out = stream.step(*seq[7])
        assert out is not None
        _assert_same(out, _full(model.encoder, _window_inputs(model.specs, seq, 7)))
        other = StreamingCore(model)(seq[7][0], seq[0][1], stream.cache())  # type: ignore[arg-type]
    assert not torch.allclose(out.tokens, other[0].tokens, atol=1e-3)


def test_recompute_encoder_and_factory() -> None:
    early, late = _model("early_fusion"), _model()
    assert isinstance(streaming_encoder(late), StreamingEncoder)
    wrapper = streaming_encoder(early)
    assert isinstance(wrapper, RecomputeEncoder)
    seq = _sequence(early.specs, 9)
    with torch.inference_mode():
        outs = [wrapper.step(f, imu) for f, imu in seq]
        assert all(o is None for o in outs[:7])
        for i in (7, 8):
            out = outs[i]
            assert out is not None
            _assert_same(out, _full(early.encoder, _window_inputs(early.specs, seq, i)))
        # the cached wrapper is valid for early fusion too (it then caches only the front-ends)
        stream = StreamingEncoder(early)
        cached = [stream.step(f, imu) for f, imu in seq][-1]
    assert cached is not None
    _assert_same(cached, _full(early.encoder, _window_inputs(early.specs, seq, 8)))


def _exact_relation(model: MaskedAutoencoder | FusionEncoder) -> tuple[dict[str, int], int]:
    stages = stage_flops(model)
    step = streaming_step_flops(model)
    t = model.specs[0].frames
    cached = stages["cacheable"]
    assert cached < stages["front_ends"] + stages["spatial"]  # the IMU front-end runs every step
    # S = F - (T - 1) / T * (frame front-ends + spatial), in integers
    assert t * step == t * stages["total"] - (t - 1) * cached
    assert stages["total"] == sum(stages[k] for k in ("front_ends", "spatial", "temporal", "cross"))
    return stages, step


def test_step_flops_tiny() -> None:
    late = _model()
    stages, step = _exact_relation(late)
    assert stages["total"] == encoder_flops(late)
    assert step < stages["total"]
    _exact_relation(_model("early_fusion"))


def test_step_flops_paper_size_meta() -> None:
    """Paper-size encoders built on the meta device (no weights): late (3+2+4) < early (768 x 12), the exact step
    relation, and its value: the spatial share (~21 %) makes a step ~0.81 of a late forward."""
    encoders = {}
    for name, arch, cross in (("late", "late_fusion", 4), ("early", "early_fusion", None)):
        config = mae_preset(arch, "paper", cross_depth=cross)  # type: ignore[arg-type]
        with torch.device("meta"):
            encoders[name] = FusionEncoder(config.modalities, config.encoder)
    late, step = _exact_relation(encoders["late"])
    early = encoder_flops(encoders["early"])
    assert late["total"] / early < 1
    share = late["cacheable"] / late["total"]
    assert step / late["total"] == pytest.approx(1 - 7 / 8 * share, rel=1e-12)
    assert 0.75 < step / late["total"] < 0.85
