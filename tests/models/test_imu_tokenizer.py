"""IMU tokenizer: chunking and encode/decode conventions, and an overfit-one-batch run of the tiny preset."""

import pytest
import torch

from models.imu_tokenizer import ImuTokenizer, sinusoidal_encoding
from models.presets import build_tokenizer, preset
from tests.models.synthetic import overfit, structured_batch


def _tiny() -> ImuTokenizer:
    model = build_tokenizer(preset("imu", "tiny"))
    assert isinstance(model, ImuTokenizer)
    return model


def _chunk_tokens(model: ImuTokenizer, x: torch.Tensor) -> torch.Tensor:
    """The pooled, normalised per-chunk tokens (B * n_chunks, dim) before the transformer."""
    chunks = x.unflatten(2, (model.n_chunks, model.chunk)).transpose(1, 2).flatten(0, 1)
    return model.pool_norm(model.pool(model.chunk_encoder(chunks).transpose(1, 2)))


def test_encode_decode_conventions_and_chunk_locality() -> None:
    model = _tiny().eval()
    x = structured_batch("imu", (2, 6, 640), torch.Generator().manual_seed(1))
    with torch.no_grad():
        codes, indices = model.encode(x)
        recon, _, _ = model(x)
        assert torch.equal(model.decode(codes), recon)
        # the conv encoder works within chunks: changing chunk 3 changes no other chunk's pooled token
        changed = x.clone()
        changed[:, :, 3 * 40 : 4 * 40] += 1.0
        moved = (_chunk_tokens(model, changed) - _chunk_tokens(model, x)).abs().amax(dim=1).view(2, 16).amax(dim=0)
    assert codes.shape == (2, 16, 5) and indices.shape == (2, 16) and recon.shape == (2, 6, 640)
    assert moved[3] > 0 and torch.all(moved[torch.arange(16) != 3] == 0)
    with pytest.raises(ValueError, match="expected IMU input"):
        model.encode(torch.zeros(1, 6, 600))


def test_sinusoidal_encoding() -> None:
    pe = sinusoidal_encoding(640, 32)
    assert pe.shape == (32, 640)
    assert torch.equal(pe[0::2, 0], torch.zeros(16)) and torch.equal(pe[1::2, 0], torch.ones(16))
    assert torch.allclose(pe[0, :5], torch.sin(torch.arange(5.0)))


def test_overfit_one_batch() -> None:
    model = _tiny()
    x = structured_batch("imu", (4, 6, 640), torch.Generator().manual_seed(0))
    history = overfit(model, "imu", x, steps=120, input_weight="chunk_encoder.0.weight")
    first, last = history[0]["l1"], history[-1]["l1"]
    assert last < 0.15 * first, f"L1 fell only from {first:.4f} to {last:.4f}"
    assert last < 0.3 * float((x - x.median()).abs().mean())  # well below the best constant
