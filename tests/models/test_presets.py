"""Presets: the paper preset's built modules (on the meta device) match table `tab:hparams_sensor_tokenizers`;
the tiny preset keeps its patch sizes and runs forward on CPU with the documented shapes."""

import pytest
import torch
from torch import nn

from models.frame_tokenizer import FrameTokenizer
from models.imu_tokenizer import ImuTokenizer
from models.presets import MODALITIES, TokenizerConfig, build_tokenizer, preset
from pipeline.errors import ConfigError

# modality: (input shape, patch, tokens per window, grid, batch size) from the paper's table
PAPER_FRAMES = {
    "rgb": ((3, 192, 192), (16, 16), 144, (12, 12)),
    "events": ((3, 192, 192), (12, 12), 256, (16, 16)),
    "lidar": ((2, 64, 512), (8, 16), 256, (8, 32)),
}


def _check_transformer(tf: nn.Module, depth: int, dim: int, heads: int, mlp_hidden: int) -> None:
    assert len(tf.blocks) == depth  # type: ignore[arg-type]
    for block in tf.blocks:  # type: ignore[union-attr]
        assert block.attn.qkv.in_features == dim and block.attn.heads == heads
        assert block.mlp.fc1.out_features == mlp_hidden


def _paper_model(modality: str) -> nn.Module:
    with torch.device("meta"):
        return build_tokenizer(preset(modality, "paper"))  # type: ignore[arg-type]


@pytest.mark.parametrize("modality", list(PAPER_FRAMES))
def test_paper_frame_tokenizers_match_the_table(modality: str) -> None:
    shape, patch, tokens, grid = PAPER_FRAMES[modality]
    model = _paper_model(modality)
    assert isinstance(model, FrameTokenizer)
    assert (model.in_channels, *model.input_hw) == shape
    embed = model.patch_embed
    assert embed.kernel_size == patch and embed.stride == patch and embed.out_channels == 384
    assert model.grid == grid and model.tokens_per_frame == tokens and model.rope_cos.shape == (tokens, 48)
    _check_transformer(model.encoder, depth=6, dim=384, heads=8, mlp_hidden=768)
    _check_transformer(model.decoder, depth=6, dim=384, heads=8, mlp_hidden=768)
    assert model.fsq.levels == (8, 8, 8, 8, 5) and model.fsq.codebook_size == 20480
    assert model.to_latent.out_features == 5 and model.from_latent.in_features == 5
    assert len(model.conv_decoder.stages) == 3 and model.conv_decoder.out_conv.out_channels == shape[0]
    with torch.device("meta"):
        recon, codes, indices = model(torch.empty(2, *shape))
    assert recon.shape == (2, *shape) and codes.shape == (2, *grid, 5) and indices.shape == (2, *grid)
    assert indices.dtype == torch.int64


def test_paper_imu_tokenizer_matches_the_table() -> None:
    model = _paper_model("imu")
    assert isinstance(model, ImuTokenizer)
    assert (model.channels, model.samples, model.chunk, model.n_chunks) == (6, 640, 40, 16)
    convs = [m for m in model.chunk_encoder if isinstance(m, nn.Conv1d)]
    assert [(c.in_channels, c.out_channels) for c in convs] == [(6, 64), (64, 128), (128, 128)]
    assert [c.kernel_size for c in convs] == [(5,)] * 3 and [c.dilation for c in convs] == [(1,), (2,), (4,)]
    decoder_convs = [m for m in model.series_decoder if isinstance(m, nn.Conv1d)]
    assert [c.dilation for c in decoder_convs] == [(4,), (2,), (1,)] and decoder_convs[-1].out_channels == 6
    assert model.pool.query.shape == (128,) and model.pool.heads == 4
    _check_transformer(model.encoder, depth=4, dim=128, heads=4, mlp_hidden=256)
    _check_transformer(model.decoder, depth=4, dim=128, heads=4, mlp_hidden=256)
    assert model.rope_cos.shape == (16, 32)
    assert model.fsq.levels == (8, 8, 8, 8, 5) and model.fsq.codebook_size == 20480
    with torch.device("meta"):
        recon, codes, indices = model(torch.empty(2, 6, 640))
    assert recon.shape == (2, 6, 640) and codes.shape == (2, 16, 5) and indices.shape == (2, 16)


@pytest.mark.parametrize("modality", MODALITIES)
def test_paper_training_hyper_parameters(modality: str) -> None:
    cfg = preset(modality, "paper")  # type: ignore[arg-type]
    assert cfg.batch_size == (2048 if modality == "imu" else 192)
    assert (cfg.epochs, cfg.lr, cfg.pct_start, cfg.grad_clip, cfg.ema_decay) == (60, 1e-3, 0.1, 0.5, 0.999)
    assert cfg.precision == "bf16-mixed" and cfg.codebook_size == 20480
    assert cfg.tokens_per_window == {"rgb": 144, "events": 256, "lidar": 256, "imu": 16}[modality]


@pytest.mark.parametrize(
    ("modality", "shape", "grid"),
    [("rgb", (3, 64, 64), (4, 4)), ("events", (3, 48, 48), (4, 4)), ("lidar", (2, 64, 256), (8, 16))],
)
def test_tiny_frame_forward_shapes(modality: str, shape: tuple[int, ...], grid: tuple[int, int]) -> None:
    cfg = preset(modality, "tiny")  # type: ignore[arg-type]
    assert cfg.patch == preset(modality, "paper").patch  # type: ignore[arg-type]
    model = build_tokenizer(cfg)
    with torch.no_grad():
        recon, codes, indices = model(torch.randn(2, *shape))
    assert recon.shape == (2, *shape) and codes.shape == (2, *grid, 5) and indices.shape == (2, *grid)
    assert codes.dtype == torch.float32 and indices.dtype == torch.int64
    assert int(indices.min()) >= 0 and int(indices.max()) < 20480
    assert torch.equal(model.fsq.indices_to_codes(indices), codes)


def test_tiny_imu_forward_shapes() -> None:
    model = build_tokenizer(preset("imu", "tiny"))
    with torch.no_grad():
        recon, codes, indices = model(torch.randn(2, 6, 640))
    assert recon.shape == (2, 6, 640) and codes.shape == (2, 16, 5) and indices.shape == (2, 16)
    assert torch.equal(model.decode(codes), recon)


def test_unknown_preset_and_bad_config_are_config_errors() -> None:
    with pytest.raises(ConfigError, match="no tokenizer preset"):
        preset("thermal", "paper")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="not divisible by the patch"):
        TokenizerConfig("rgb", 3, 3, (100, 100), (16, 16), 64, 2, 2, 4, 2.0, 32)
