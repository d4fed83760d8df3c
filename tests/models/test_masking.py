"""Tube masking: keep-fraction statistics against closed forms and numpy, the IMU's Beta keep, exact rounded
budgets, the tube property, empty modalities at the rates the Beta marginals predict, reproducibility."""

import math

import numpy as np
import pytest
import torch
from scipy import stats

from models.masking import (
    MaskingConfig,
    TubeMask,
    full_masks,
    half_integer_gamma,
    kept_counts,
    masks_from_visible,
    sample_keep_fractions,
    sample_masks,
)
from models.modalities import modality_table

DRAWS = 30000
PAPER = modality_table("paper")
FRAMES = ("rgb", "events", "lidar")


def _draw(seed: int = 0, n: int = DRAWS):
    return sample_keep_fractions(PAPER, MaskingConfig(), n, torch.Generator().manual_seed(seed))


def test_frame_keeps_sum_to_0_6_and_ratios_lie_in_0_4_to_1() -> None:
    draw = _draw()
    keeps = torch.stack([draw.keep[m] for m in FRAMES], dim=1)
    assert torch.allclose(keeps.sum(dim=1), torch.full((DRAWS,), 0.6, dtype=torch.float64), atol=1e-12)
    ratios = 1 - keeps
    assert ratios.min() >= 0.4 and ratios.max() <= 1.0
    assert abs(float(ratios.mean()) - 0.8) < 4 * float(ratios.std()) / math.sqrt(DRAWS)  # the table's mean r = 0.8


@pytest.mark.parametrize("g", [0.5, 1.0, 2.0])
def test_keep_mean_and_variance_per_concentration(g: float) -> None:
    """Mean 0.2 and variance 0.36 * 2 / (9 (3g + 1)) per modality (the Dirichlet marginal Beta(g, 2g), scaled)."""
    draw = _draw()
    assert draw.concentration is not None
    chosen = draw.concentration == g
    n = int(chosen.sum())
    assert abs(n - DRAWS / 3) < 4 * math.sqrt(DRAWS * (1 / 3) * (2 / 3))  # g uniform over {0.5, 1, 2}
    variance = 0.36 * 2 / (9 * (3 * g + 1))
    for m in FRAMES:
        k = draw.keep[m][chosen]
        assert abs(float(k.mean()) - 0.2) < 4 * math.sqrt(variance / n)
        sq = (k - k.mean()) ** 2
        assert abs(float(sq.mean()) - variance) < 5 * float(sq.std()) / math.sqrt(n)


@pytest.mark.parametrize("g", [0.5, 1.0, 2.0])
def test_keep_distribution_matches_numpy_dirichlet(g: float) -> None:
    """Two-sample KS against numpy's own Dirichlet sampler (independent of the chi-square Gamma construction)."""
    draw = _draw(seed=1)
    assert draw.concentration is not None
    ours = draw.keep["rgb"][draw.concentration == g].numpy()
    reference = 0.6 * np.random.default_rng(0).dirichlet([g, g, g], size=ours.size)[:, 0]
    assert stats.ks_2samp(ours, reference).pvalue > 1e-3


def test_imu_keep_is_0_2_plus_half_beta_2_5() -> None:
    keep = _draw().keep["imu"]
    mean, sd = 0.2 + 0.5 * 2 / 7, 0.5 * math.sqrt(10 / 392)  # 0.342857, 0.0799
    assert keep.min() >= 0.2 and keep.max() <= 0.7
    assert abs(float(keep.mean()) - mean) < 4 * sd / math.sqrt(DRAWS)
    kurtosis = 3 - 0.12  # Beta(2, 5): the sample sd's standard error is sd * sqrt((kurtosis - 1) / (4 N))
    assert abs(float(keep.std()) - sd) < 4 * sd * math.sqrt((kurtosis - 1) / (4 * DRAWS))
    assert stats.kstest(((keep - 0.2) / 0.5).numpy(), stats.beta(2, 5).cdf).pvalue > 1e-3


def test_gamma_construction_moments() -> None:
    g = torch.Generator().manual_seed(3)
    for alpha in (0.5, 1.0, 2.0, 5.0):
        x = half_integer_gamma(torch.full((DRAWS,), alpha, dtype=torch.float64), g)
        assert abs(float(x.mean()) - alpha) < 4 * math.sqrt(alpha / DRAWS)
    with pytest.raises(ValueError, match=r"multiples of 0\.5"):
        half_integer_gamma(torch.tensor([0.3], dtype=torch.float64), g)
    with pytest.raises(ValueError, match=r"multiples of 0\.5"):
        MaskingConfig(concentrations=(0.7,))


def test_kept_counts_are_the_rounded_budget_exactly() -> None:
    seed, n = 5, 2000
    draw = _draw(seed, n)
    masks = sample_masks(PAPER, MaskingConfig(), n, torch.Generator().manual_seed(seed))  # the same draws first
    for spec in PAPER:
        expected = torch.floor(draw.keep[spec.name] * spec.tubes + 0.5).long()
        assert torch.equal(masks[spec.name].n_kept, expected)
        assert torch.equal(masks[spec.name].visible.sum(dim=1), expected)
    assert torch.equal(kept_counts(torch.tensor([0.5 / 144, 0.49 / 144, 1.0], dtype=torch.float64), 144),
                       torch.tensor([1, 0, 144]))  # round half up, within [0, tubes]


def test_tubes_span_every_time_step_and_indices_are_ascending() -> None:
    masks = sample_masks(PAPER, MaskingConfig(), 64, torch.Generator().manual_seed(2))
    for spec in PAPER:
        mask = masks[spec.name]
        tokens = mask.visible_tokens(spec.steps).view(64, spec.steps, spec.tubes)
        assert tokens.shape[1] * tokens.shape[2] == spec.tokens
        assert torch.equal(tokens, tokens[:, :1].expand_as(tokens))  # one spatial mask for all T steps
        assert int(mask.index.shape[1]) == int(mask.n_kept.max())
        for b in range(64):
            kept = mask.index[b, mask.valid[b]]
            assert torch.equal(kept, mask.visible[b].nonzero().squeeze(1))  # ascending, exactly the visible tubes
            assert not mask.index[b, ~mask.valid[b]].any()  # padding points at tube 0


def test_empty_modalities_occur_at_the_beta_marginal_rate() -> None:
    """n_kept = 0 when 0.6 p * tubes < 0.5, p ~ Beta(g, 2g): about 7.6 % of RGB draws at g = 0.5 (144 tubes)."""
    draw = _draw(seed=4)
    assert draw.concentration is not None
    for spec in PAPER[:3]:
        empty = kept_counts(draw.keep[spec.name], spec.tubes) == 0
        for g in (0.5, 1.0, 2.0):
            chosen = draw.concentration == g
            expected = stats.beta(g, 2 * g).cdf(0.5 / (0.6 * spec.tubes))
            observed = float(empty[chosen].double().mean())
            assert abs(observed - expected) < 4 * math.sqrt(expected * (1 - expected) / int(chosen.sum())) + 1e-4
    assert stats.beta(0.5, 1.0).cdf(0.5 / (0.6 * 144)) > 0.07
    assert not (kept_counts(draw.keep["imu"], 16) == 0).any()  # the IMU always keeps >= round(0.2 * 16) = 3


def test_masks_are_reproducible_from_the_generator() -> None:
    a = sample_masks(PAPER, MaskingConfig(), 8, torch.Generator().manual_seed(7))
    b = sample_masks(PAPER, MaskingConfig(), 8, torch.Generator().manual_seed(7))
    c = sample_masks(PAPER, MaskingConfig(), 8, torch.Generator().manual_seed(8))
    assert all(torch.equal(a[m].visible, b[m].visible) for m in a)
    assert not all(torch.equal(a[m].visible, c[m].visible) for m in a)


def test_fixed_policy_keeps_the_same_count_in_every_sample() -> None:
    rgb = modality_table("paper", 8, ("rgb",))
    masks = sample_masks(rgb, MaskingConfig(policy="fixed"), 16, torch.Generator().manual_seed(0))
    assert torch.equal(masks["rgb"].n_kept, torch.full((16,), 29))  # round(0.2 * 144)


def test_explicit_and_full_masks() -> None:
    visible = torch.tensor([[False, True, False, True], [False, False, False, False]])
    mask = masks_from_visible({"rgb": visible})["rgb"]
    assert torch.equal(mask.index, torch.tensor([[1, 3], [0, 0]]))
    assert torch.equal(mask.valid, torch.tensor([[True, True], [False, False]]))
    empty = TubeMask.from_visible(torch.zeros(3, 5, dtype=torch.bool))
    assert empty.index.shape == (3, 0) and not empty.n_kept.any()
    full = full_masks(PAPER, 2)
    assert all(bool(full[s.name].valid.all()) and full[s.name].index.shape == (2, s.tubes) for s in PAPER)
