"""Key-padding blocks: the same parameters and outputs as models.blocks.Block without padding; valid outputs
independent of padded content and of the amount of padding; all-padding rows finite and zeroed."""

import torch

from models.blocks import Block
from models.masked_blocks import BlockStack, MaskedBlock, key_padding_mask
from models.rope import rope_tables, sequence_positions

DIM, HEADS = 32, 4


def _tables(n: int) -> tuple[torch.Tensor, torch.Tensor]:
    return rope_tables(sequence_positions(n).expand(n, 4), DIM // HEADS)


def test_key_padding_mask_opens_key_0_only_in_rows_without_valid_tokens() -> None:
    valid = torch.tensor([[True, False, True], [False, False, False]])
    mask = key_padding_mask(valid)
    assert mask.shape == (2, 1, 1, 3)
    assert mask[0, 0, 0].tolist() == [True, False, True] and mask[1, 0, 0].tolist() == [True, False, False]


def test_masked_block_matches_the_plain_block() -> None:
    plain, masked = Block(DIM, HEADS, 2.0), MaskedBlock(DIM, HEADS, 2.0)
    masked.load_state_dict(plain.state_dict())
    x, (cos, sin) = torch.randn(2, 10, DIM), _tables(10)
    assert torch.allclose(plain(x, cos, sin), masked(x, cos, sin), atol=1e-6)


def test_valid_outputs_ignore_padding_content_and_length() -> None:
    stack = BlockStack(2, DIM, HEADS, 2.0)
    x = torch.randn(2, 12, DIM)
    valid = torch.arange(12) < torch.tensor([[7], [12]])
    cos, sin = _tables(12)
    out = stack(x, cos, sin, valid)[-1]
    noisy = torch.where(valid[..., None], x, 1e3 * torch.randn_like(x))
    assert torch.equal(stack(noisy, cos, sin, valid)[-1][valid], out[valid])
    assert not out[~valid].any()  # padded rows zeroed
    alone = stack(x[:1, :7], cos[:7], sin[:7], valid[:1, :7])[-1]  # the same sample without padding
    assert torch.allclose(alone[0], out[0, :7], atol=1e-5)


def test_rows_without_valid_tokens_stay_finite_and_zero() -> None:
    stack = BlockStack(2, DIM, HEADS, 2.0)
    valid = torch.zeros(3, 5, dtype=torch.bool)
    valid[0, :2] = True
    outputs = stack(torch.randn(3, 5, DIM), *_tables(5), valid)
    assert len(outputs) == 2 and all(torch.isfinite(o).all() for o in outputs)
    assert not outputs[-1][1:].any()
    empty = stack(torch.randn(3, 0, DIM), *_tables(0), torch.zeros(3, 0, dtype=torch.bool))
    assert empty[-1].shape == (3, 0, DIM)
