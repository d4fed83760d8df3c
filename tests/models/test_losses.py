"""Reconstruction losses: SiLog's zero, scale invariance, masking and empty-mask behaviour; the LiDAR loss ignores
invalid pixels; the balanced events loss does not reward predicting all zeros on a sparse target."""

import math

import pytest
import torch

from models.losses import events_loss, l1_loss, lidar_loss, reconstruction_loss, silog


def _lidar_target(b: int = 2, h: int = 8, w: int = 16, valid_share: float = 0.7) -> torch.Tensor:
    valid = (torch.rand(b, h, w) < valid_share).float()
    log_range = (math.log(5) + 2 * torch.rand(b, h, w)) * valid
    return torch.stack([log_range, valid], dim=1)


def test_silog_is_zero_at_a_perfect_prediction_with_finite_gradient() -> None:
    target = torch.randn(2, 8, 16)
    pred = target.clone().requires_grad_(True)
    loss = silog(pred, target, torch.ones(2, 8, 16, dtype=torch.bool))
    loss.backward()
    assert loss.item() == pytest.approx(0.0, abs=1e-6)
    assert pred.grad is not None and torch.isfinite(pred.grad).all()


def test_silog_is_scale_invariant_at_lambda_one() -> None:
    target, pred = torch.randn(3, 8, 16), torch.randn(3, 8, 16)
    valid = torch.rand(3, 8, 16) > 0.3
    base = silog(pred, target, valid, lam=1.0)
    scaled = silog(pred + math.log(7.5), target, valid, lam=1.0)  # log(7.5 * range)
    per_image_scales = silog(pred + torch.tensor([0.3, -2.0, 5.0]).view(3, 1, 1), target, valid, lam=1.0)
    assert scaled.item() == pytest.approx(base.item(), abs=1e-5)
    assert per_image_scales.item() == pytest.approx(base.item(), abs=1e-5)
    assert silog(pred + math.log(7.5), target, valid, lam=0.85).item() > base.item() + 0.1  # lambda < 1 is not


def test_silog_and_lidar_loss_are_finite_with_an_empty_mask() -> None:
    pred = torch.randn(2, 2, 8, 16, requires_grad=True)
    target = torch.zeros(2, 2, 8, 16)
    assert silog(pred[:, 0], target[:, 0], torch.zeros(2, 8, 16, dtype=torch.bool)).item() == 0.0
    total, parts = lidar_loss(pred, target)
    total.backward()
    assert math.isfinite(total.item()) and parts["l1"] == 0.0 and parts["silog"] == 0.0
    assert pred.grad is not None and torch.isfinite(pred.grad).all()


def test_lidar_invalid_pixels_do_not_matter() -> None:
    target = _lidar_target()
    pred = torch.randn(2, 2, 8, 16)
    invalid = target[:, 1] < 0.5
    pred_perturbed, target_perturbed = pred.clone(), target.clone()
    pred_perturbed[:, 0][invalid] += 100 * torch.randn(int(invalid.sum()))
    target_perturbed[:, 0][invalid] = 3.0  # whatever the stage wrote there
    assert not torch.equal(pred_perturbed, pred) and not torch.equal(target_perturbed, target)
    base, parts = lidar_loss(pred, target)
    perturbed, parts_perturbed = lidar_loss(pred_perturbed, target_perturbed)
    assert perturbed.item() == pytest.approx(base.item(), rel=1e-6)
    assert parts_perturbed == pytest.approx(parts)


def test_lidar_loss_parts_and_validity_bce() -> None:
    target = _lidar_target()
    perfect = torch.stack([target[:, 0], 40 * (target[:, 1] - 0.5)], dim=1)  # confident, correct validity logits
    total, parts = lidar_loss(perfect, target)
    assert set(parts) == {"l1", "silog", "validity_bce"}
    assert total.item() == pytest.approx(0.0, abs=1e-6)
    flipped = torch.stack([target[:, 0], -40 * (target[:, 1] - 0.5)], dim=1)
    assert lidar_loss(flipped, target)[1]["validity_bce"] > 10


def _sparse_events(active_share: float = 0.01) -> torch.Tensor:
    active = torch.rand(4, 1, 48, 48) < active_share
    return torch.randn(4, 3, 48, 48).sign() * (0.5 + torch.rand(4, 3, 48, 48)) * active


def test_events_all_zero_prediction_is_not_near_optimal_on_a_sparse_target() -> None:
    target = _sparse_events(0.01)
    zeros = torch.zeros_like(target)
    good_but_noisy = target + 0.05 * torch.randn_like(target)  # right events, small error everywhere
    # plain L1 prefers predicting nothing at all ...
    assert l1_loss(zeros, target)[0] < l1_loss(good_but_noisy, target)[0]
    # ... the balanced loss prefers the prediction that has the events
    zero_loss, parts = events_loss(zeros, target)
    assert events_loss(good_but_noisy, target)[0] < 0.2 * zero_loss
    assert parts["active_share"] == pytest.approx(0.01, abs=0.005)
    # the cost of predicting nothing does not shrink with sparsity: half the mean active magnitude
    mean_active = target.abs()[target.abs() > 1e-3].mean()
    assert zero_loss.item() == pytest.approx(0.5 * mean_active.item(), rel=1e-4)
    assert events_loss(torch.zeros_like(target), _sparse_events(0.001))[0] > 0.3


def test_events_loss_with_no_events_is_plain_l1() -> None:
    target = torch.zeros(2, 3, 12, 12)
    pred = 0.1 * torch.randn(2, 3, 12, 12)
    assert events_loss(pred, target)[0].item() == pytest.approx(pred.abs().mean().item(), rel=1e-6)


def test_dispatch_and_shape_check() -> None:
    x = torch.randn(2, 6, 640)
    assert reconstruction_loss("imu", x, x)[0].item() == 0.0
    assert set(reconstruction_loss("rgb", x, torch.zeros_like(x))[1]) == {"l1"}
    with pytest.raises(ValueError, match="does not match"):
        reconstruction_loss("rgb", x, x[:, :3])
    with pytest.raises(ValueError, match="unknown modality"):
        reconstruction_loss("thermal", x, x)  # type: ignore[arg-type]
