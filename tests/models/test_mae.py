"""The MAEs on the tiny preset (T = 2): output shapes and loss terms, no leak from masked inputs, batch / padding
invariance with empty modalities, a modality no sample keeps, the optimizer split, and overfitting one batch."""

import pytest
import torch
from torch.nn.functional import interpolate

from models.mae import MaskedAutoencoder
from models.mae_presets import mae_preset
from models.masking import Masks, masks_from_visible
from models.modalities import ModalitySpec
from models.optim import split_parameters

FRAMES = 2
VARIANTS = {
    "late": dict(architecture="late_fusion"),
    "late_full_attention": dict(architecture="late_fusion", full_attention=True),
    "early": dict(architecture="early_fusion"),
}


def _model(variant: str = "late", seed: int = 0) -> MaskedAutoencoder:
    torch.manual_seed(seed)
    return MaskedAutoencoder(mae_preset(preset="tiny", frames=FRAMES, **VARIANTS[variant])).eval()  # type: ignore[arg-type]


def _inputs(specs: tuple[ModalitySpec, ...], b: int, seed: int = 0) -> dict:
    g = torch.Generator().manual_seed(seed)
    return {s.name: torch.randn((b, *s.input_shape), generator=g) for s in specs}


def _visible(specs: tuple[ModalitySpec, ...], counts: list[dict[str, int]], seed: int = 0) -> Masks:
    """Masks keeping counts[b][modality] random tubes in sample b."""
    g = torch.Generator().manual_seed(seed)
    visible = {}
    for s in specs:
        rows = [torch.randperm(s.tubes, generator=g) < c[s.name] for c in counts]
        visible[s.name] = torch.stack(rows)
    return masks_from_visible(visible)


# sample 0 keeps no RGB tube, sample 1 no event tube; the kept counts differ everywhere (padding)
COUNTS = [
    {"rgb": 0, "events": 3, "lidar": 20, "imu": 4},
    {"rgb": 10, "events": 0, "lidar": 50, "imu": 16},
    {"rgb": 16, "events": 16, "lidar": 1, "imu": 3},
]


def _pixel_visible(spec: ModalitySpec, visible: torch.Tensor) -> torch.Tensor:
    """(B, tubes) -> a bool tensor broadcastable to the raw input, True on the samples of visible tubes."""
    if spec.is_sequence:
        return visible.repeat_interleave(spec.patch[1], dim=1)[:, None, :]  # (B, 1, samples)
    grid = visible.view(-1, *spec.grid).repeat_interleave(spec.patch[0], 1).repeat_interleave(spec.patch[1], 2)
    return grid[:, None, None]  # (B, 1, 1, H, W)


def test_shapes_and_loss_terms() -> None:
    model = _model()
    specs = model.specs
    masks = _visible(specs, COUNTS)
    encoded = model.encoder(_inputs(specs, 3), masks)
    slots = sum(s.steps * int(masks[s.name].index.shape[1]) for s in specs)
    assert encoded.tokens.shape == (3, slots, 96) and len(encoded.layers) == 2
    assert torch.equal(encoded.pre_norm, encoded.layers[-1])
    visible = torch.cat([masks[s.name].visible_tokens(s.steps) for s in specs], dim=1)
    assert torch.equal(encoded.window_visible, visible)
    assert encoded.to_window().shape == (3, 336, 96)
    predictions = model.decoder(encoded)
    assert {m: p.shape for m, p in predictions.items()} == {
        "rgb": (3, 32, 5), "events": (3, 32, 5), "lidar": (3, 256, 5), "imu": (3, 16, 5)}
    targets = {s.name: torch.zeros(3, FRAMES, *s.grid, 5) if not s.is_sequence else torch.zeros(3, 16, 5)
               for s in specs}
    losses = model.loss(_inputs(specs, 3), targets, masks)
    assert set(losses) == {"loss"} | {f"{m}{k}" for m in predictions for k in ("", "/masked", "/visible")}
    assert torch.allclose(losses["loss"], torch.stack([losses[m] for m in predictions]).sum())
    expected_rgb = (predictions["rgb"].abs().mean(-1) * ~masks["rgb"].visible_tokens(FRAMES)).sum() / (
        ~masks["rgb"].visible_tokens(FRAMES)).sum()
    assert torch.allclose(losses["rgb/masked"], expected_rgb, atol=1e-6)


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_masked_inputs_do_not_leak(variant: str) -> None:
    """Perturbing every masked patch / chunk leaves the encoder outputs and the predictions bit-identical."""
    model = _model(variant)
    specs = model.specs
    masks = _visible(specs, COUNTS)
    inputs = _inputs(specs, 3)
    g = torch.Generator().manual_seed(9)
    perturbed = {s.name: torch.where(_pixel_visible(s, masks[s.name].visible), inputs[s.name],
                                     inputs[s.name] + 10 * torch.randn(inputs[s.name].shape, generator=g))
                 for s in specs}
    with torch.no_grad():
        a, b = model.encoder(inputs, masks), model.encoder(perturbed, masks)
        assert torch.equal(a.tokens, b.tokens) and all(torch.equal(x, y) for x, y in zip(a.layers, b.layers))
        pa, pb = model.decoder(a), model.decoder(b)
        assert all(torch.equal(pa[m], pb[m]) for m in pa)
        touched = dict(inputs, lidar=torch.where(_pixel_visible(specs[2], masks["lidar"].visible),
                                                 perturbed["lidar"] + 1.0, inputs["lidar"]))
        assert not torch.equal(model.encoder(touched, masks).tokens, a.tokens)  # visible input does matter


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_sample_alone_equals_sample_in_a_padded_batch(variant: str) -> None:
    model = _model(variant)
    specs = model.specs
    masks = _visible(specs, COUNTS)
    inputs = _inputs(specs, 3)
    with torch.no_grad():
        batch = model.encoder(inputs, masks)
        batch_pred = model.decoder(batch)
        for b in range(3):
            one = masks_from_visible({m: masks[m].visible[b:b + 1] for m in masks})
            alone = model.encoder({m: x[b:b + 1] for m, x in inputs.items()}, one)
            assert torch.allclose(alone.to_window()[0], batch.to_window()[b], atol=1e-5)
            for la, lb in zip(alone.layers, batch.layers):
                assert torch.allclose(alone.to_window(la)[0], batch.to_window(lb)[b], atol=1e-5)
            alone_pred = model.decoder(alone)
            assert all(torch.allclose(alone_pred[m][0], batch_pred[m][b], atol=1e-5) for m in alone_pred)


def test_a_modality_no_sample_keeps() -> None:
    model = _model().train()
    specs = model.specs
    counts = [dict(c, rgb=0) for c in COUNTS]
    masks = _visible(specs, counts)
    assert masks["rgb"].index.shape == (3, 0)
    targets = {s.name: torch.rand(3, s.tokens, 5) * 2 - 1 for s in specs}
    losses = model.loss(_inputs(specs, 3), targets, masks)
    losses["loss"].backward()
    assert all(torch.isfinite(v) for v in losses.values()) and float(losses["rgb/visible"].detach()) == 0.0
    assert all(torch.isfinite(p.grad).all() for p in model.parameters() if p.grad is not None)
    assert model.encoder.spatial["rgb"].get_parameter("blocks.0.attn.qkv.weight").grad is None  # stage skipped


def test_optimizer_split_sends_heads_and_non_matrices_to_adamw() -> None:
    model = _model()
    muon, adamw = split_parameters(model)
    heads = {id(p) for p in model.decoder.heads.parameters()}
    assert heads <= {id(p) for p in adamw} and not heads & {id(p) for p in muon}
    assert id(model.decoder.mask_tokens) in {id(p) for p in adamw}
    assert all(p.ndim == 2 for p in muon)


def _smooth_batch(specs: tuple[ModalitySpec, ...], b: int, g: torch.Generator) -> tuple[dict, dict]:
    """Inputs and FSQ-valued targets from one smooth random field per modality: a masked token's target is close
    to its visible neighbours' (as real tokenizer codes are), and every input patch carries its own target."""
    levels = torch.tensor([8, 8, 8, 8, 5])
    half = (levels // 2).float()
    inputs, targets = {}, {}
    for s in specs:
        if s.is_sequence:
            field = torch.tanh(interpolate(torch.randn(b, 5, 4, generator=g), size=s.tubes, mode="linear"))
            target = field.transpose(1, 2)  # (B, 16, 5)
            inputs[s.name] = field[:, :1].repeat_interleave(s.patch[1], dim=2).expand(-1, 6, -1).contiguous()
        else:
            field = torch.tanh(interpolate(torch.randn(b * s.frames, 5, 3, 3, generator=g), size=s.grid,
                                           mode="bicubic"))
            target = field.permute(0, 2, 3, 1).unflatten(0, (b, s.frames)).flatten(1, 3)  # (B, T*gh*gw, 5)
            pixels = interpolate(field, size=s.input_hw, mode="bilinear")[:, :s.in_channels]
            inputs[s.name] = pixels.unflatten(0, (b, s.frames))
        codes = torch.round(target * half).clamp(-half, half - (levels % 2 == 0).float())
        targets[s.name] = codes / half
    return inputs, targets


OVERFIT_STEPS = 100
# final / first loss: measured 0.25-0.37 (1 thread, seeds 0-7) and 0.28-0.33 (2 threads, seeds 0-4); final / the
# median constant's loss: 0.39-0.49 and 0.38-0.45. This seed: 0.254 and 0.386 (1 thread), 0.277 and 0.421 (2).
OVERFIT_BOUND = 0.5
CONSTANT_BOUND = 0.6


def test_overfits_one_batch() -> None:
    """AdamW on one fixed batch and mask (the conftest's single thread; the same bound holds at 2 threads, which
    run about 10x slower on the shared 2-core VM): the loss falls below half its start and well below the
    L1-optimal constant (the per-dimension median of the targets)."""
    model = _model(seed=0).train()
    specs = model.specs
    g = torch.Generator().manual_seed(0)
    masks = model.sample_masks(2, g)
    inputs, targets = _smooth_batch(specs, 2, g)
    optimizer = torch.optim.AdamW(model.parameters(), lr=5e-3, weight_decay=0.0)
    history = []
    for _ in range(OVERFIT_STEPS):
        losses = model.loss(inputs, targets, masks)
        optimizer.zero_grad()
        losses["loss"].backward()
        optimizer.step()
        history.append({k: float(v.detach()) for k, v in losses.items()})
    assert history[-1]["loss"] < OVERFIT_BOUND * history[0]["loss"]
    median = {m: t.flatten(0, 1).median(dim=0).values for m, t in targets.items()}  # the L1-optimal constant
    constant = sum(float((targets[m] - median[m]).abs().mean()) for m in targets)
    assert history[-1]["loss"] < CONSTANT_BOUND * constant
