"""QA figure of one window: its RGB, event (first channel) and LiDAR range frames side by side, and its IMU."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure


def write_window_figure(path: Path, arrays: dict[str, np.ndarray], sequence: str) -> None:
    """PNG of window `arrays` (`layout.ARRAYS` without the window axis): one column per frame."""
    frames = arrays["rgb"].shape[0]
    fig = Figure(figsize=(2.0 * frames, 8.0))
    grid = fig.add_gridspec(4, frames, height_ratios=[2, 2, 1, 2])
    ev_scale = float(np.nanmax(np.abs(arrays["events"][:, 0]))) or 1.0
    rng_max = float(np.max(arrays["lidar_range_m"])) or 1.0
    for k in range(frames):
        ax = fig.add_subplot(grid[0, k])
        ax.imshow(arrays["rgb"][k].transpose(1, 2, 0))
        ax.set_title(f"frame {k}", fontsize=8)
        ax = fig.add_subplot(grid[1, k])
        ax.imshow(arrays["events"][k, 0].astype(np.float32), cmap="seismic", vmin=-ev_scale, vmax=ev_scale)
        ax = fig.add_subplot(grid[2, k])
        ax.imshow(arrays["lidar_range_m"][k], cmap="turbo", vmin=0, vmax=rng_max, aspect="auto")
        for a in fig.axes[-3:]:
            a.set_xticks([])
            a.set_yticks([])
    ax = fig.add_subplot(grid[3, :])
    imu = arrays["imu"]
    t_s = np.arange(imu.shape[0]) / imu.shape[0] * 1.6
    for c, name in enumerate(("ax", "ay", "az")):
        ax.plot(t_s, imu[:, c], lw=0.8, label=f"{name} (m/s^2)")
    ax2 = ax.twinx()
    for c, name in enumerate(("gx", "gy", "gz")):
        ax2.plot(t_s, imu[:, 3 + c], lw=0.8, ls="--", label=f"{name} (rad/s)")
    ax.set_xlabel("time in the IMU window (s)")
    ax.legend(loc="upper left", fontsize=7, ncol=3)
    ax2.legend(loc="upper right", fontsize=7, ncol=3)
    fig.suptitle(f"{sequence}: first window (rows: RGB, events channel 0, LiDAR range forward crop; IMU body frame)")
    fig.savefig(path, dpi=70, metadata={"Software": None})
