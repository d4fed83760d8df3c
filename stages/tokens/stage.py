"""`octo tokens`: the frozen tokenizers applied to every window of one sequence (`stages.tokens.layout`).

Each tokenizer is the EMA model of its train_tokenizer output, fed exactly what its training saw
(`stages.train_tokenizer.api.FrozenTokenizer`); windows are processed one windows-shard at a time (bounded memory),
and each frame is encoded on its own, so the bytes do not depend on the batch or the thread count beyond what
torch's kernels give (checked by a test at 1 and 2 threads).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from pipeline.config import to_jsonable
from pipeline.errors import OctoError
from pipeline.progress import progress
from pipeline.shards import ShardWriter
from pipeline.stage_contract import StageInputs
from stages.tokens.layout import SAMPLES_STREAM, STAGE_NAME, array_name
from stages.tokens.params import TokensParams, check_params
from stages.train_tokenizer.api import FrozenTokenizer, load_tokenizer
from stages.windows.api import FRAME_ARRAY, WindowDataset, shard_dir, windows_table


def _tokenizers(root: Path, modalities: tuple[str, ...]) -> dict[str, FrozenTokenizer]:
    missing = [m for m in modalities if not (root / m).is_dir()]
    if missing:
        raise OctoError(f"{root}: no tokenizer for {missing}; train them first (`octo train-tokenizer data "
                        f"--modality {missing[0]}`, or `dvc repro`)")
    found = {m: load_tokenizer(root / m) for m in modalities}
    for m, tok in found.items():
        if tok.config.modality != m:
            raise OctoError(f"{root / m}: holds a {tok.config.modality} tokenizer, not {m}; retrain it")
    return found


def run(params: TokensParams, inputs: StageInputs, out: Path) -> int:
    """Run the stage (see the module docstring). Returns 0."""
    p = params
    check_params(p)
    if p.threads:
        torch.set_num_threads(p.threads)
    windows_dir, root = Path(inputs["windows"]), Path(inputs["tokenizers"])  # type: ignore[arg-type]
    tokenizers = _tokenizers(root, p.modalities)
    table = windows_table(windows_dir).to_pydict()
    if not table["window"]:
        raise OctoError(f"{windows_dir}: no windows; nothing to tokenize")
    data = WindowDataset([windows_dir], sorted(set(table["split"])), arrays=[FRAME_ARRAY[m] for m in p.modalities])
    by_shard: dict[int, list[int]] = {}
    for i, row in enumerate(data.rows):
        by_shard.setdefault(int(row["shard"]), []).append(i)
    inputs_used = {"windows": windows_dir, **{f"tokenizer_{m}": root / m for m in p.modalities}}
    with ShardWriter(out, STAGE_NAME, to_jsonable(p), inputs_used) as writer:
        for shard, items in progress(sorted(by_shard.items()), desc="tokens", unit="shard"):
            order = sorted(items, key=lambda i: int(data.rows[i]["index"]))
            if [int(data.rows[i]["index"]) for i in order] != list(range(len(order))):
                raise OctoError(f"{windows_dir}: shard {shard} does not hold windows 0..n-1; rerun `octo windows`")
            for m, tok in tokenizers.items():
                encoded = [tok.encode_frames(data[i][FRAME_ARRAY[m]].numpy()) for i in order]
                for kind, k in (("codes", 0), ("indices", 1)):
                    path = writer.add_file(SAMPLES_STREAM, f"{shard_dir(shard)}/{array_name(m, kind)}", kind="npy")
                    np.save(path, np.stack([e[k] for e in encoded]))
            writer.count(SAMPLES_STREAM, "windows", len(order))
        writer.set_info(SAMPLES_STREAM, sequence=str(table["sequence"][0]), windows=len(data),
                        tokenizers={m: {"sha256": t.sha256, "preset_input_hw": list(t.config.input_hw),
                                        "grid": list(t.config.grid), "fsq_levels": list(t.config.fsq_levels)}
                                    for m, t in tokenizers.items()})
    return 0
