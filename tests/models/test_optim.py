"""Optimizers: the Muon/AdamW split, OneCycle schedules without momentum cycling, and the parameter EMA."""

import pytest
import torch
from torch import nn
from torch.optim import AdamW, Muon

from models.optim import EMA, build_optimizers, split_parameters
from models.presets import MODALITIES, build_tokenizer, preset


@pytest.mark.parametrize("modality", MODALITIES)
def test_every_parameter_in_exactly_one_group_and_muon_gets_hidden_matrices(modality: str) -> None:
    model = build_tokenizer(preset(modality, "tiny"))  # type: ignore[arg-type]
    optimizers, _ = build_optimizers(model, lr=1e-3, weight_decay=0.05, total_steps=100)
    muon, adamw = (opt for opt in optimizers)
    assert isinstance(muon, Muon) and isinstance(adamw, AdamW)
    muon_ids = [id(p) for g in muon.param_groups for p in g["params"]]
    adamw_ids = [id(p) for g in adamw.param_groups for p in g["params"]]
    all_ids = [id(p) for p in model.parameters()]
    assert sorted(muon_ids + adamw_ids) == sorted(all_ids)  # exactly once each
    assert all(p.ndim == 2 for g in muon.param_groups for p in g["params"])
    names = {id(p): n for n, p in model.named_parameters()}
    muon_names = {names[i] for i in muon_ids}
    assert all(n.endswith(".weight") for n in muon_names)
    assert any(".attn.qkv." in n for n in muon_names) and any(".mlp.fc2." in n for n in muon_names)
    for excluded in ("to_latent.weight", "from_latent.weight"):
        assert excluded not in muon_names
    for name, p in model.named_parameters():
        if p.ndim != 2:
            assert id(p) in adamw_ids, name  # conv kernels, biases, norms, learned queries
    decay_group, no_decay_group = adamw.param_groups
    assert all(p.ndim >= 2 for p in decay_group["params"]) and no_decay_group["weight_decay"] == 0.0
    assert muon.defaults["adjust_lr_fn"] == "match_rms_adamw"


def test_one_cycle_schedule_peaks_at_pct_start_and_leaves_momentum_alone() -> None:
    model = nn.Sequential(nn.Linear(4, 8), nn.GELU(), nn.Linear(8, 2))
    optimizers, schedulers = build_optimizers(model, lr=1e-3, weight_decay=0.0, total_steps=100, pct_start=0.1)
    lrs, momenta = [], []
    for _ in range(100):
        model(torch.randn(3, 4)).sum().backward()
        for opt in optimizers:
            opt.step()
            opt.zero_grad()
        for sched in schedulers:
            sched.step()
        lrs.append(optimizers[0].param_groups[0]["lr"])
        momenta.append(optimizers[0].param_groups[0]["momentum"])
    assert max(lrs) == pytest.approx(1e-3, rel=0.05) and 8 <= lrs.index(max(lrs)) <= 10
    assert lrs[-1] < 1e-6
    assert set(momenta) == {0.95}


def test_too_few_steps_for_the_warm_up_is_a_clear_error() -> None:
    with pytest.raises(ValueError, match="total_steps"):
        build_optimizers(nn.Linear(2, 2), lr=1e-3, weight_decay=0.0, total_steps=10, pct_start=0.1)


def test_split_without_latent_exclusions_puts_every_linear_on_muon() -> None:
    model = nn.Sequential(nn.Linear(4, 8), nn.Conv1d(8, 8, 3), nn.LayerNorm(8))
    muon, adamw = split_parameters(model)
    assert [p.shape for p in muon] == [torch.Size([8, 4])]
    assert len(adamw) == 5  # linear bias, conv weight and bias, norm weight and bias


def test_ema_update_warms_up_then_averages_with_decay() -> None:
    model = nn.Linear(3, 2)
    ema = EMA(model, decay=0.9)
    current = model.weight.detach().clone()
    expected = current.clone()
    for n in range(30):
        with torch.no_grad():
            model.weight.add_(1.0)
        ema.update(model)
        current += 1.0
        d = min(0.9, (1 + n) / (10 + n))  # warm-up; reaches 0.9 at n = 71, after this loop
        expected = d * expected + (1 - d) * current
        assert torch.allclose(ema.shadow["weight"], expected, atol=1e-5)
    late = EMA(model, decay=0.9)
    late.num_updates = 1000
    shadow_before = late.shadow["weight"].clone()
    with torch.no_grad():
        model.weight.add_(1.0)
    late.update(model)
    assert torch.allclose(late.shadow["weight"], 0.9 * shadow_before + 0.1 * model.weight.detach(), atol=1e-6)


def test_ema_averaged_context_restores_and_state_round_trips() -> None:
    model = nn.Linear(3, 2)
    ema = EMA(model, decay=0.9)
    with torch.no_grad():
        model.weight.add_(1.0)
    ema.update(model)
    averaged_weight = ema.shadow["weight"].clone()
    trained = model.weight.detach().clone()
    assert not torch.allclose(averaged_weight, trained)
    with ema.averaged(model) as averaged:
        assert torch.equal(averaged.weight, averaged_weight)
    assert torch.equal(model.weight, trained)
    restored = EMA(nn.Linear(3, 2), decay=0.5)
    restored.load_state_dict(ema.state_dict())
    assert restored.decay == 0.9 and restored.num_updates == 1
    assert torch.equal(restored.shadow["weight"], averaged_weight)
    other = nn.Linear(3, 2)
    ema.copy_to(other)
    assert torch.equal(other.weight, averaged_weight)
