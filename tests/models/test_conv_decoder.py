"""CNN decoder: patch factorisation into three stages, anisotropic pixel shuffle, ICNR init, output shapes."""

import pytest
import torch
from torch.nn.functional import interpolate
from torch.nn.functional import pixel_shuffle as torch_pixel_shuffle

from models.conv_decoder import ConvDecoder, UpStage, pixel_shuffle, upsample_factors


@pytest.mark.parametrize(
    ("patch", "factors"),
    [
        (16, (4, 2, 2)),
        (12, (3, 2, 2)),
        (8, (2, 2, 2)),
        (1, (1, 1, 1)),
        (7, (7, 1, 1)),
        (32, (4, 4, 2)),
        (18, (3, 3, 2)),
    ],
)
def test_upsample_factors(patch: int, factors: tuple[int, int, int]) -> None:
    assert upsample_factors(patch) == factors


def test_pixel_shuffle_matches_torch_when_square_and_handles_anisotropic() -> None:
    x = torch.randn(2, 4 * 9, 3, 5)
    assert torch.equal(pixel_shuffle(x, 3, 3), torch_pixel_shuffle(x, 3))
    y = torch.arange(2 * 4 * 3 * 1.0).reshape(1, 2 * 4, 1, 3)  # C=1 after shuffle by (2, 4)
    out = pixel_shuffle(y, 2, 4)
    assert out.shape == (1, 1, 2, 12)
    assert out[0, 0, 1, 4 * 2 + 3].item() == y[0, 1 * 4 + 3, 0, 2].item()  # sub-pixel (1, 3) of cell (0, 2)


def test_icnr_init_upsamples_like_nearest_neighbour() -> None:
    stage = UpStage(8, 4, 2, 4)
    x = torch.randn(1, 8, 3, 5)
    expanded = pixel_shuffle(stage.expand(x), 2, 4)
    nearest = interpolate(stage.expand(x)[:, ::8], scale_factor=(2, 4), mode="nearest")
    assert torch.allclose(expanded, nearest)


@pytest.mark.parametrize(("patch", "grid"), [((16, 16), (2, 3)), ((12, 12), (2, 2)), ((8, 16), (2, 4))])
def test_decoder_output_shape(patch: tuple[int, int], grid: tuple[int, int]) -> None:
    decoder = ConvDecoder(in_channels=16, width=16, out_channels=2, patch=patch)
    out = decoder(torch.randn(2, 16, *grid))
    assert out.shape == (2, 2, grid[0] * patch[0], grid[1] * patch[1])
    assert [s.expand.out_channels for s in decoder.stages] == [
        16 * upsample_factors(patch[0])[i] * upsample_factors(patch[1])[i] // 2**i for i in range(3)
    ]
