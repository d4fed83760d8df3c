"""FSQ: implicit-codebook bijection, value sets, the atanh-shifted bound, the straight-through gradient, fp32
quantisation under bf16/autocast, and codebook-usage statistics."""

import math

import pytest
import torch

from models.fsq import FSQ, codebook_usage

LEVELS = (8, 8, 8, 8, 5)


@pytest.fixture
def fsq() -> FSQ:
    return FSQ(LEVELS)


def test_codebook_size_is_prod_levels(fsq: FSQ) -> None:
    assert fsq.codebook_size == 20480 == math.prod(LEVELS)
    assert fsq.dim == 5


def test_indices_are_a_bijection_onto_the_codebook(fsq: FSQ) -> None:
    indices = torch.arange(fsq.codebook_size)
    codes = fsq.indices_to_codes(indices)
    assert torch.equal(fsq.codes_to_indices(codes), indices)
    assert torch.unique(codes, dim=0).shape[0] == fsq.codebook_size


def test_codes_to_indices_to_codes_is_identity(fsq: FSQ) -> None:
    _, indices = fsq(3 * torch.randn(4096, 5))
    codes = fsq.indices_to_codes(indices)
    assert torch.equal(fsq.indices_to_codes(fsq.codes_to_indices(codes)), codes)


def test_value_sets_per_dimension(fsq: FSQ) -> None:
    z = torch.cat([3 * torch.randn(20000, 5), torch.full((1, 5), 50.0), torch.full((1, 5), -50.0)])
    codes, indices = fsq(z)
    eight = torch.tensor([-1, -0.75, -0.5, -0.25, 0, 0.25, 0.5, 0.75])
    five = torch.tensor([-1, -0.5, 0, 0.5, 1])
    for d in range(4):
        assert torch.equal(torch.unique(codes[:, d]), eight)
    assert torch.equal(torch.unique(codes[:, 4]), five)
    assert codes.dtype == torch.float32 and indices.dtype == torch.int64
    assert int(indices.min()) == 0 and int(indices.max()) == 20479  # the -50 and +50 rows, by hand


def test_zero_latent_maps_to_zero_code(fsq: FSQ) -> None:
    assert torch.allclose(fsq.bound(torch.zeros(5)), torch.zeros(5), atol=1e-6)
    codes, indices = fsq(torch.zeros(2, 5))
    assert torch.equal(codes, torch.zeros(2, 5))
    assert indices.tolist() == [4 * (1 + 8 + 64 + 512) + 2 * 4096] * 2  # level index 4 on L=8, 2 on L=5


def test_straight_through_gradient_is_bound_derivative_over_half_width(fsq: FSQ) -> None:
    z = 2 * torch.randn(3, 5)
    jac_codes = torch.autograd.functional.jacobian(lambda t: fsq(t)[0], z)
    jac_bound = torch.autograd.functional.jacobian(fsq.bound, z)
    half_width = torch.tensor([4.0, 4, 4, 4, 2])
    assert torch.allclose(jac_codes, jac_bound / half_width.view(1, 5, 1, 1), atol=1e-7)
    assert jac_codes.abs().sum() > 0


def test_bf16_and_autocast_inputs_give_fp32_indices(fsq: FSQ) -> None:
    z = (3 * torch.randn(4096, 5)).to(torch.bfloat16)
    codes_bf16, idx_bf16 = fsq(z)
    _, idx_fp32 = fsq(z.float())
    assert codes_bf16.dtype == torch.float32
    assert torch.equal(idx_bf16, idx_fp32)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        _, idx_autocast = fsq(z.float())
    assert torch.equal(idx_autocast, idx_fp32)
    # the check has teeth: rounding the bounded value in bf16 does move codes
    bf16_bound = (torch.tanh(z + fsq._shift.bfloat16()) * fsq._half_l.bfloat16() - fsq._offset.bfloat16()).round()
    assert not torch.equal(fsq.codes_to_indices(bf16_bound.float() / torch.tensor([4.0, 4, 4, 4, 2])), idx_fp32)


def test_check_indices_rejects_out_of_range(fsq: FSQ) -> None:
    fsq.check_indices(torch.tensor([0, 20479]))
    for bad in (-1, 20480):
        with pytest.raises(RuntimeError, match="outside"):
            fsq.check_indices(torch.tensor([0, bad]))


def test_codebook_usage() -> None:
    uniform = codebook_usage(torch.arange(20480), 20480)
    assert uniform["perplexity"] == pytest.approx(20480, rel=1e-9) and uniform["used_share"] == 1.0
    single = codebook_usage(torch.zeros(100, dtype=torch.int64), 20480)
    assert single["perplexity"] == pytest.approx(1.0) and single["used_share"] == pytest.approx(0.01)
    # a batch smaller than the codebook that never repeats a code uses all it can
    small = codebook_usage(torch.tensor([3, 17, 900, 20000]), 20480)
    assert small["used_share"] == 1.0 and small["perplexity"] == pytest.approx(4.0)
    half = codebook_usage(torch.tensor([5, 5, 7, 7]), 20480)
    assert half["used_share"] == 0.5 and half["perplexity"] == pytest.approx(2.0)
