"""The modality table: the paper's token grids and counts, the tiny preset's grids, token order, 4-D positions
(the IMU's chunk times on the frames' axis) and the target layouts."""

import pytest
import torch

from models.modalities import modality_table, split_window, window_offsets, window_positions


def test_paper_table() -> None:
    specs = {s.name: s for s in modality_table("paper")}
    assert [s.index for s in specs.values()] == [0, 1, 2, 3]
    grids = {m: s.grid for m, s in specs.items()}
    assert grids == {"rgb": (12, 12), "events": (16, 16), "lidar": (8, 32), "imu": (1, 16)}
    assert {m: s.tokens for m, s in specs.items()} == {"rgb": 1152, "events": 2048, "lidar": 2048, "imu": 16}
    assert {m: s.input_shape for m, s in specs.items()} == {
        "rgb": (8, 3, 192, 192), "events": (8, 3, 192, 192), "lidar": (8, 2, 64, 512), "imu": (6, 640)}
    assert specs["imu"].steps == 1 and specs["rgb"].steps == 8
    assert sum(s.tokens for s in specs.values()) == 5264
    assert window_offsets(tuple(specs.values())) == {"rgb": 0, "events": 1152, "lidar": 3200, "imu": 5248}


def test_tiny_table_has_the_tiny_tokenizer_grids() -> None:
    grids = {s.name: s.grid for s in modality_table("tiny")}
    assert grids == {"rgb": (4, 4), "events": (4, 4), "lidar": (8, 16), "imu": (1, 16)}
    assert [s.name for s in modality_table("tiny", 1, ("rgb",))] == ["rgb"]
    with pytest.raises(ValueError, match="subset"):
        modality_table("tiny", 8, ("thermal",))  # type: ignore[arg-type]


def test_token_order_is_time_major_then_row_major() -> None:
    lidar = modality_table("paper")[2]
    pos = lidar.positions()
    gh, gw = lidar.grid
    for t, u1, u2 in [(0, 0, 0), (0, 0, 31), (0, 1, 0), (3, 5, 7), (7, 7, 31)]:
        assert pos[t * gh * gw + u1 * gw + u2].tolist() == [t, u1, u2, 2]


def test_imu_chunks_sit_on_the_frames_time_axis() -> None:
    imu = modality_table("paper")[3].positions()
    assert torch.allclose(imu[:, 0], torch.arange(16) / 2 - 0.25)  # 16 chunks over 8 frame periods, centred
    assert not imu[:, 1:3].any() and (imu[:, 3] == 3).all()
    assert float(imu[:, 0].mean()) == pytest.approx(3.5)  # the frames' centre


def test_target_layouts_and_window_split() -> None:
    specs = modality_table("tiny", 2)
    rgb = specs[0]
    grid_targets = torch.randn(3, 2, 4, 4, 5)
    flat = rgb.flatten_tokens(grid_targets)
    assert flat.shape == (3, 32, 5) and torch.equal(flat[:, 1 * 16 + 2 * 4 + 3], grid_targets[:, 1, 2, 3])
    assert torch.equal(rgb.unflatten_tokens(flat), grid_targets)
    assert torch.equal(rgb.flatten_tokens(flat), flat)
    with pytest.raises(ValueError, match="tokens a window"):
        rgb.flatten_tokens(torch.randn(3, 31, 5))
    window = torch.randn(2, sum(s.tokens for s in specs), 7)
    parts = split_window(window, specs)
    assert {m: p.shape[1] for m, p in parts.items()} == {"rgb": 32, "events": 32, "lidar": 256, "imu": 16}
    assert window_positions(specs).shape == (336, 4)
