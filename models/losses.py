"""Per-modality reconstruction losses of the tokenizers; each returns (total, parts) with float parts for logging.

Conventions (targets as the tokenizers see them; predictions are raw decoder outputs of the same shape):
* RGB (B, 3, H, W) in [-1, 1]: L1.
* events (B, C, H, W) filter-bank channels, mostly 0: balanced L1, ``0.5 * mean|e| over active pixels +
  0.5 * mean|e| over inactive pixels`` (active: |target| > eps in any channel). Each set is averaged over its own
  pixels, so the few active pixels weigh as much as all the inactive ones: with plain L1 on a target that is 1%
  active, predicting all zeros costs ~1% of the active magnitude and beats a good but slightly noisy prediction;
  here it costs half the active magnitude. If one set is empty the other takes the whole weight.
* LiDAR target (B, 2, H, W): channel 0 log(range_m) (0 where invalid), channel 1 validity 0/1. The prediction is
  (log-range, validity logit). Total = L1 on log-range over valid pixels + SiLog (lambda 0.85) over valid pixels +
  BCE-with-logits on validity over all pixels, each with weight 1.
* IMU (B, 6, T) mean-removed and fixed-scaled (`stages.windows.api.model_input`): L1.
"""

from __future__ import annotations

from torch import Tensor
from torch.nn.functional import binary_cross_entropy_with_logits
from torch.nn.functional import l1_loss as _l1

from models.presets import Modality

LossResult = tuple[Tensor, dict[str, float]]


def _check_shapes(pred: Tensor, target: Tensor) -> None:
    if pred.shape != target.shape:
        raise ValueError(f"prediction shape {tuple(pred.shape)} does not match target shape {tuple(target.shape)}")


def l1_loss(pred: Tensor, target: Tensor) -> LossResult:
    """Mean absolute error over all elements (RGB, IMU)."""
    _check_shapes(pred, target)
    l1 = _l1(pred.float(), target.float())
    return l1, {"l1": float(l1.detach())}


def events_loss(pred: Tensor, target: Tensor, eps: float = 1e-3) -> LossResult:
    """Balanced active/inactive L1 on (B, C, H, W) filter-bank frames (weights in the module docstring)."""
    _check_shapes(pred, target)
    err = (pred.float() - target.float()).abs()  # (B, C, H, W)
    active = (target.abs() > eps).any(dim=1, keepdim=True).expand_as(err).float()
    n_active, n_inactive = active.sum(), (1 - active).sum()
    mean_active = (err * active).sum() / n_active.clamp(min=1)
    mean_inactive = (err * (1 - active)).sum() / n_inactive.clamp(min=1)
    w_active, w_inactive = 0.5 * (n_active > 0).float(), 0.5 * (n_inactive > 0).float()
    total = (w_active * mean_active + w_inactive * mean_inactive) / (w_active + w_inactive)
    return total, {
        "active_l1": float(mean_active.detach()),
        "inactive_l1": float(mean_inactive.detach()),
        "l1": float(err.mean().detach()),
        "active_share": float(n_active.detach() / err.numel()),
    }


def silog(pred_log: Tensor, target_log: Tensor, valid: Tensor, lam: float = 0.85, eps: float = 1e-6) -> Tensor:
    """Scale-invariant log error per image, averaged over images with a valid pixel.

    pred_log, target_log: (B, H, W) log depth/range; valid: (B, H, W) bool. Per image with d = pred - target on valid
    pixels: sqrt(max(mean(d^2) - lam * mean(d)^2, 0) + eps) - sqrt(eps), so it is 0 at a perfect prediction, has a
    finite gradient there, and is 0 (not NaN) for an image or batch without valid pixels. No x10 factor.
    """
    mask = valid.float()
    d = (pred_log.float() - target_log.float()) * mask
    n = mask.sum(dim=(1, 2))
    mean_d = d.sum(dim=(1, 2)) / n.clamp(min=1)
    mean_d2 = (d * d).sum(dim=(1, 2)) / n.clamp(min=1)
    per_image = (mean_d2 - lam * mean_d**2).clamp(min=0).add(eps).sqrt() - eps**0.5
    has_valid = (n > 0).float()
    return (per_image * has_valid).sum() / has_valid.sum().clamp(min=1)


def lidar_loss(pred: Tensor, target: Tensor, silog_lambda: float = 0.85) -> LossResult:
    """(B, 2, H, W) prediction (log-range, validity logit) vs target (log-range, validity 0/1)."""
    _check_shapes(pred, target)
    if pred.shape[1] != 2:
        raise ValueError(f"LiDAR loss expects 2 channels (log-range, validity), got {pred.shape[1]}")
    pred_log, logit = pred[:, 0].float(), pred[:, 1].float()
    target_log, target_valid = target[:, 0].float(), target[:, 1].float()
    valid = target_valid > 0.5
    mask = valid.float()
    l1 = ((pred_log - target_log).abs() * mask).sum() / mask.sum().clamp(min=1)
    si = silog(pred_log, target_log, valid, silog_lambda)
    bce = binary_cross_entropy_with_logits(logit, target_valid)
    total = l1 + si + bce
    return total, {"l1": float(l1.detach()), "silog": float(si.detach()), "validity_bce": float(bce.detach())}


def reconstruction_loss(modality: Modality, pred: Tensor, target: Tensor) -> LossResult:
    """The paper's reconstruction loss for a modality (table `tab:hparams_sensor_tokenizers`)."""
    if modality == "events":
        return events_loss(pred, target)
    if modality == "lidar":
        return lidar_loss(pred, target)
    if modality in ("rgb", "imu"):
        return l1_loss(pred, target)
    raise ValueError(f"unknown modality {modality!r}; expected one of rgb, events, lidar, imu")
