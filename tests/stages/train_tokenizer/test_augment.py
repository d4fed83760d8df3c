"""IMU training augmentation: each output channel is its input channel, maybe reversed in time (the same for every
channel of a window), times a sign and a gain in the stated range; the draws repeat for the same (seed, step,
rank) and differ for another step."""

from __future__ import annotations

import math

import torch

from stages.train_tokenizer.augment import LOG_SCALE_RANGE, augment_imu, step_generator


def test_each_channel_is_a_signed_scaled_maybe_reversed_copy() -> None:
    t = torch.linspace(0.1, 1.0, 40)
    x = torch.stack([t * (c + 1) for c in range(6)])[None].repeat(64, 1, 1)  # (64, 6, 40): ramps, no symmetry
    y = augment_imu(x, step_generator(seed=0, step=0, rank=0))
    assert y.shape == x.shape
    reversed_windows = 0
    signs, gains = [], []
    for b in range(x.shape[0]):
        gain = y[b, :, -1] / x[b, :, -1]  # not reversed: the ends keep their place
        rev_gain = y[b, :, -1] / x[b, :, 0]
        forward = torch.allclose(y[b], x[b] * gain[:, None], rtol=1e-5)
        backward = torch.allclose(y[b], x[b].flip(-1) * rev_gain[:, None], rtol=1e-5)
        assert forward != backward  # reversal is all channels or none
        g = gain if forward else rev_gain
        reversed_windows += backward
        signs += torch.sign(g).tolist()
        gains += g.abs().tolist()
    assert 16 <= reversed_windows <= 48  # p = 1/2 over 64 windows
    assert 0.35 < signs.count(-1.0) / len(signs) < 0.65
    assert math.exp(-LOG_SCALE_RANGE) - 1e-6 <= min(gains) and max(gains) <= math.exp(LOG_SCALE_RANGE) + 1e-6
    assert max(gains) > 1.5 and min(gains) < 0.7  # the range is used


def test_draws_repeat_for_a_step_and_differ_between_steps_and_ranks() -> None:
    x = torch.randn(8, 6, 640)
    a = augment_imu(x, step_generator(3, 10, 0))
    torch.testing.assert_close(a, augment_imu(x, step_generator(3, 10, 0)), rtol=0, atol=0)
    assert not torch.allclose(a, augment_imu(x, step_generator(3, 11, 0)))
    assert not torch.allclose(a, augment_imu(x, step_generator(3, 10, 1)))
