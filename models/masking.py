"""Tube masking for the MAEs (MultiMAE / 4M style): per-sample keep fractions, exact kept counts, random tubes.

Policy "dirichlet" (the paper's section 3.3): per sample g is drawn uniformly from `concentrations` ({0.5, 1, 2}),
shares p ~ Dirichlet(g, ..., g) over the frame modalities present (RGB, events, LiDAR), and the masking ratio is
r_s = 1 - min(1, 3/5 p_s), i.e. the keep fraction k_s = min(1, 0.6 p_s). Since p_s <= 1 the `min` never acts: the
keep fractions add up to exactly 0.6 in every sample, each has mean 0.2 and variance 0.36 * 2 / (9 (3g + 1)), and
the mean masking ratio is 0.8 (the hyper-parameter table's r = 0.8). Policy "fixed" (the RGB-only baselines): every
frame modality keeps `fixed_keep` (0.2: the same mean ratio 0.8). The IMU, when present, keeps
k = 0.2 + 0.5 * Beta(2, 5) (mean 0.342857, sd 0.0799, in [0.2, 0.7]) under both policies.

Exact budget: a modality keeps n = floor(k * tubes + 0.5) tubes (round half up), a uniformly random subset of its
tubes; a tube is a patch location across all T frames, or one IMU chunk (`models.modalities`). The paper's text keeps
IMU tokens "independently with Bernoulli parameter" k; here the IMU also keeps an exact count (the same mean, without
the binomial spread), as every other modality. A frame modality can keep 0 tubes (k * tubes < 0.5: about 7.7 % of
the RGB draws at g = 0.5 in the paper preset); the encoder handles an empty modality explicitly.

Randomness comes only from the `torch.Generator` passed in (CPU), in this order: the g index, the Gamma draws of
the Dirichlet, the IMU Beta draws, then one uniform noise row per modality in table order. Gamma variates use the
exact chi-square construction Gamma(m / 2, 1) = sum of m squared N(0, 1) / 2, so concentrations and Beta parameters
must be positive multiples of 0.5 (the paper's all are).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import torch
from torch import Tensor

from models.modalities import ModalitySpec
from models.presets import Modality


def _is_half_integer(x: float) -> bool:
    return x > 0 and float(2 * x).is_integer()


@dataclass(frozen=True)
class MaskingConfig:
    """The masking policy (module docstring)."""

    policy: Literal["dirichlet", "fixed"] = "dirichlet"
    concentrations: tuple[float, ...] = (0.5, 1.0, 2.0)  # g, drawn uniformly per sample
    keep_total: float = 0.6  # the paper's 3/5: keep fraction k_s = min(1, keep_total * p_s)
    fixed_keep: float = 0.2  # policy "fixed": keep fraction of every frame modality
    imu_keep_min: float = 0.2
    imu_keep_scale: float = 0.5
    imu_beta: tuple[float, float] = (2.0, 5.0)

    def __post_init__(self) -> None:
        shapes = (*self.concentrations, *self.imu_beta)
        if not self.concentrations or not all(_is_half_integer(a) for a in shapes):
            raise ValueError(f"concentrations and Beta parameters must be positive multiples of 0.5, got {shapes}")
        if not (0.0 <= self.fixed_keep <= 1.0 and 0.0 < self.keep_total <= 1.0):
            raise ValueError(f"keep fractions must lie in [0, 1], got {self.fixed_keep}, {self.keep_total}")
        if not (self.imu_keep_min >= 0.0 and self.imu_keep_min + self.imu_keep_scale <= 1.0):
            raise ValueError(f"IMU keep range [{self.imu_keep_min}, +{self.imu_keep_scale}] leaves [0, 1]")


@dataclass(frozen=True)
class TubeMask:
    """One modality's mask for a batch: which tubes each sample keeps, also as padded ascending indices.

    visible (B, tubes) bool; index (B, K) int64, the kept tubes in ascending order, padded with 0 where `valid`
    (B, K) bool is False; K is the largest kept count in the batch (0 when no sample keeps a tube).
    """

    visible: Tensor
    index: Tensor
    valid: Tensor

    @classmethod
    def from_visible(cls, visible: Tensor) -> TubeMask:
        """Build from a (B, tubes) bool tensor (on a device with data: the kept count sets K)."""
        b, n = visible.shape
        counts = visible.sum(dim=1)
        k = int(counts.max()) if b else 0
        ramp = torch.arange(n, device=visible.device)
        order = torch.where(visible, ramp, ramp + n).argsort(dim=1)[:, :k]  # kept tubes first, ascending
        valid = torch.arange(k, device=visible.device) < counts[:, None]
        return cls(visible, torch.where(valid, order, 0), valid)

    @property
    def n_kept(self) -> Tensor:
        """(B,) int64 kept tubes per sample."""
        return self.valid.sum(dim=1)

    def visible_tokens(self, steps: int) -> Tensor:
        """(B, steps * tubes) bool per window token of the modality (time-major): a tube is all or nothing."""
        return self.visible.repeat(1, steps)

    def to(self, device: torch.device | str) -> TubeMask:
        """The same mask on `device` (e.g. "meta" for shape-only runs)."""
        return TubeMask(self.visible.to(device), self.index.to(device), self.valid.to(device))


Masks = dict[Modality, TubeMask]


@dataclass(frozen=True)
class KeepDraw:
    """Keep fractions before rounding: keep {modality: (B,) float64}; concentration (B,) float64, the g of each
    sample (None under the "fixed" policy)."""

    keep: dict[Modality, Tensor]
    concentration: Tensor | None


def half_integer_gamma(alpha: Tensor, generator: torch.Generator) -> Tensor:
    """Gamma(alpha, 1) variates, float64, shape of `alpha`; every alpha a positive multiple of 0.5."""
    dof = (2 * alpha).round()
    if bool((dof < 1).any()) or not torch.equal(dof, 2 * alpha):
        raise ValueError(f"Gamma shapes must be positive multiples of 0.5, got {alpha.unique().tolist()}")
    m = int(dof.max()) if alpha.numel() else 0
    z = torch.randn((*alpha.shape, m), generator=generator, dtype=torch.float64, device=generator.device)
    return 0.5 * (z.square() * (torch.arange(m, device=generator.device) < dof[..., None])).sum(dim=-1)


def sample_keep_fractions(
    specs: tuple[ModalitySpec, ...], config: MaskingConfig, batch: int, generator: torch.Generator
) -> KeepDraw:
    """Per-sample keep fraction of every modality in `specs` (module docstring)."""
    frames = [s.name for s in specs if not s.is_sequence]
    at = generator.device
    keep: dict[Modality, Tensor] = {}
    concentration = None
    if config.policy == "dirichlet":
        choices = torch.tensor(config.concentrations, dtype=torch.float64, device=at)
        concentration = choices[torch.randint(len(choices), (batch,), generator=generator, device=at)]
        gammas = half_integer_gamma(concentration[:, None].expand(batch, len(frames)), generator)
        shares = gammas / gammas.sum(dim=1, keepdim=True)
        keep.update(zip(frames, (config.keep_total * shares).clamp(max=1.0).unbind(dim=1)))
    else:
        keep.update((name, torch.full((batch,), config.fixed_keep, dtype=torch.float64, device=at)) for name in frames)
    if any(s.is_sequence for s in specs):
        a, b = (torch.full((batch,), v, dtype=torch.float64, device=at) for v in config.imu_beta)
        ga, gb = half_integer_gamma(a, generator), half_integer_gamma(b, generator)
        keep["imu"] = config.imu_keep_min + config.imu_keep_scale * ga / (ga + gb)
    return KeepDraw(keep, concentration)


def kept_counts(keep: Tensor, tubes: int) -> Tensor:
    """(B,) keep fractions -> (B,) int64 kept tubes, floor(keep * tubes + 0.5) within [0, tubes]."""
    return torch.floor(keep * tubes + 0.5).long().clamp(0, tubes)


def random_visible(counts: Tensor, tubes: int, generator: torch.Generator) -> Tensor:
    """(B,) kept counts -> (B, tubes) bool with exactly counts[b] True entries, a uniform random subset."""
    noise = torch.rand(counts.shape[0], tubes, generator=generator, device=generator.device)
    rank = noise.argsort(dim=1).argsort(dim=1)
    return rank < counts[:, None]


def sample_masks(
    specs: tuple[ModalitySpec, ...],
    config: MaskingConfig,
    batch: int,
    generator: torch.Generator,
    device: torch.device | str = "cpu",
) -> Masks:
    """Draw a batch of tube masks (on CPU from `generator`, then moved to `device`)."""
    draw = sample_keep_fractions(specs, config, batch, generator)
    return {
        s.name: TubeMask.from_visible(random_visible(kept_counts(draw.keep[s.name], s.tubes), s.tubes, generator))
        .to(device)
        for s in specs
    }


def masks_from_visible(visible: dict[Modality, Tensor]) -> Masks:
    """Masks from explicit (B, tubes) bool visibility per modality (tests, leave-one-modality-out evaluation)."""
    return {name: TubeMask.from_visible(v) for name, v in visible.items()}


def full_masks(specs: tuple[ModalitySpec, ...], batch: int, device: torch.device | str = "cpu") -> Masks:
    """Every tube visible (inference, probes, FLOP counts)."""
    ones = {s.name: torch.ones(batch, s.tubes, dtype=torch.bool, device="cpu") for s in specs}
    return {name: TubeMask.from_visible(v).to(device) for name, v in ones.items()}
