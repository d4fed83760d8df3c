"""QA figure: a few held-out frames (IMU windows) beside the tokenizer's reconstruction."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch
from matplotlib.figure import Figure
from torch import nn

from models.presets import TokenizerConfig
from stages.train_tokenizer.trainer import fit_input
from stages.windows.api import FrameDataset

SHOWN = 4


def _image(x: np.ndarray, modality: str) -> tuple[np.ndarray, dict[str, Any]]:
    """(C, H, W) model input or output -> what imshow draws (and its arguments)."""
    if modality == "rgb":
        return np.clip((x.transpose(1, 2, 0) + 1) / 2, 0, 1), {}
    if modality == "events":
        return x[0], {"cmap": "seismic", "vmin": -1.0, "vmax": 1.0}
    return x[0], {"cmap": "turbo", "vmin": 0.0, "vmax": 5.0, "aspect": "auto"}  # LiDAR log range


@torch.no_grad()
def write_reconstructions(path: Path, model: nn.Module, config: TokenizerConfig, held_out: FrameDataset,
                          device: torch.device) -> None:
    """PNG: for SHOWN evenly spread held-out items, the input (top) and the reconstruction (bottom)."""
    picks = np.linspace(0, len(held_out) - 1, min(SHOWN, len(held_out))).astype(int)
    x = fit_input(torch.stack([held_out[int(i)][0] for i in picks]).to(device), config)
    pred = model(x)[0].float().cpu().numpy()
    x_np = x.cpu().numpy()
    fig = Figure(figsize=(3.0 * len(picks), 5.0))
    for k in range(len(picks)):
        for row, (arr, label) in enumerate(((x_np[k], "held-out input"), (pred[k], "reconstruction"))):
            ax = fig.add_subplot(2, len(picks), row * len(picks) + k + 1)
            if config.modality == "imu":
                for c in range(arr.shape[0]):
                    ax.plot(arr[c], lw=0.6)
            else:
                image, kwargs = _image(arr, config.modality)
                ax.imshow(image, **kwargs)
                ax.set_xticks([])
                ax.set_yticks([])
            ax.set_title(f"{label} {int(picks[k])}", fontsize=8)
    fig.suptitle(f"{config.modality} tokenizer: held-out inputs and reconstructions (EMA weights)")
    fig.savefig(path, dpi=70, metadata={"Software": None})
