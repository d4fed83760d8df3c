"""The token targets of the seed-11 windows: what the frozen tokenizers give for every stored frame, the same
bytes at 1 and 2 threads, the checkpoints' hashes in the manifest, and clear errors for missing tokenizers."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from pipeline.errors import OctoError
from pipeline.shards import sha256_file
from stages.tokens.api import TokenArrays, open_tokens, tokenizer_hashes
from stages.tokens.params import TokensParams
from stages.tokens.stage import run
from stages.train_tokenizer.api import load_tokenizer
from stages.train_tokenizer.trainer import fit_input
from stages.windows.api import FRAME_ARRAY, FrameDataset, windows_table

MODALITIES = ("rgb", "events", "lidar", "imu")


@pytest.fixture(scope="module")
def tokens_run(tokens_seed11: Path) -> Path:
    return tokens_seed11


def test_tokens_are_the_frozen_tokenizers_codes_of_every_window(tokens_run: Path, windows_seed11_run: Path,
                                                                 tokenizers_seed11: Path) -> None:
    torch.set_num_threads(1)
    tokens = open_tokens(tokens_run)
    table = windows_table(windows_seed11_run).to_pydict()
    arrays = TokenArrays(tokens)
    for modality in MODALITIES:
        tok = load_tokenizer(tokenizers_seed11 / modality)
        # an independent path to the same inputs: the tokenizer training's own dataset over every split
        frames = FrameDataset([windows_seed11_run], ["train", "val", "test"], modality, tok.stats)  # type: ignore[arg-type]
        by_key = {(it[4], it[5], it[3]): i for i, it in enumerate(frames.items)}  # (sequence, window, slot)
        for w in range(len(table["window"])):
            codes = arrays.get(modality, "codes", table["shard"][w], table["index"][w])
            indices = arrays.get(modality, "indices", table["shard"][w], table["index"][w])
            slots = [-1] if modality == "imu" else range(codes.shape[0])
            assert np.all(np.abs(codes) <= 1.0) and codes.dtype == np.float32 and indices.dtype == np.int32
            fsq: Any = tok.model.fsq
            np.testing.assert_array_equal(fsq.indices_to_codes(torch.from_numpy(indices).long()).numpy(), codes)
            for slot in slots:
                key = (table["sequence"][w], table["window"][w], slot)
                if key not in by_key:  # a frame FrameDataset gives once, under the first window holding it
                    continue
                x = fit_input(frames[by_key[key]][0][None], tok.config)
                _, want_idx = tok.model.encode(x)  # type: ignore[operator]
                got_idx = indices if modality == "imu" else indices[slot]
                np.testing.assert_array_equal(got_idx, want_idx.flatten().numpy(), err_msg=f"{modality} {key}")
    hashes = tokenizer_hashes(tokens)
    assert hashes == {m: sha256_file(tokenizers_seed11 / m / "model" / "tokenizer.pt") for m in MODALITIES}


def test_token_shapes_follow_the_tokenizer_grids(tokens_run: Path, windows_seed11_run: Path,
                                                 tokenizers_seed11: Path) -> None:
    arrays = TokenArrays(open_tokens(tokens_run))
    frames = np.load(windows_seed11_run / "samples" / "shard_00000" / f"{FRAME_ARRAY['rgb']}.npy", mmap_mode="r")
    for modality in MODALITIES:
        config = load_tokenizer(tokenizers_seed11 / modality).config
        codes = arrays.get(modality, "codes", 0, 0)
        n_tokens = config.grid[0] * config.grid[1]
        want = (n_tokens, 5) if modality == "imu" else (frames.shape[1], n_tokens, 5)
        assert codes.shape == want, modality


def test_the_same_bytes_at_two_threads(tokens_run: Path, windows_seed11_run: Path, tokenizers_seed11: Path,
                                       tmp_path: Path) -> None:
    other = tmp_path / "tokens"
    assert run(replace(TokensParams(), threads=2), {"windows": windows_seed11_run, "tokenizers": tokenizers_seed11},
               other) == 0
    files = sorted(p.relative_to(tokens_run) for p in (tokens_run / "samples").rglob("*.npy"))
    assert files
    for rel in files:
        assert (tokens_run / rel).read_bytes() == (other / rel).read_bytes(), rel


def test_a_missing_tokenizer_is_a_clear_error(windows_seed11_run: Path, tokenizers_seed11: Path,
                                              tmp_path: Path) -> None:
    partial = tmp_path / "tokenizers"
    partial.mkdir()
    (partial / "rgb").symlink_to(tokenizers_seed11 / "rgb")
    with pytest.raises(OctoError, match=r"no tokenizer for \['events', 'lidar', 'imu'\].*octo train-tokenizer"):
        run(TokensParams(), {"windows": windows_seed11_run, "tokenizers": partial}, tmp_path / "out")
    assert not (tmp_path / "out").exists()
