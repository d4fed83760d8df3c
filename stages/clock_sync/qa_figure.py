"""QA figure of one sensor's clock fit: innovation and residual over main time, gate-rejected pulses marked."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from schemas.units import NS_PER_S
from stages.clock_sync.kalman import ClockFit


def write_qa_figure(path: Path, sensor: str, fit: ClockFit, gate_sigma: float, summary: str,
                    missed_seconds: list[int]) -> None:
    """PNG at `path`: top, forward innovation (µs) with the +-gate band; bottom, smoothed-map residual (µs).

    Gate-rejected pulses are red crosses, seconds without a pulse (missed or rejected by the decode) grey
    lines. The first pulse (innovation against the prior) is left out of the innovation scale.
    """
    t0_ns = int(fit.t_ns[0])
    t_s = t0_ns / NS_PER_S + (fit.t_ns - t0_ns).astype(np.float64) / NS_PER_S
    innov_us = fit.innovation_s * 1e6
    band_us = gate_sigma * np.sqrt(fit.innovation_var_s2) * 1e6
    resid_us = (fit.t_ns - fit.fitted_pulse_times()).astype(np.float64) / 1e3
    rej = fit.rejected
    fig = Figure(figsize=(10, 6), dpi=100)
    FigureCanvasAgg(fig)
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    ax1.plot(t_s, innov_us, ".", ms=3, label="innovation")
    scale = ~rej
    scale[0] = t_s.size == 1
    lims = [1.5 * float(np.abs(innov_us[scale] if scale.any() else innov_us).max())]
    off = " (off scale)" if float(np.median(band_us[scale] if scale.any() else band_us)) > lims[0] else ""
    ax1.plot(t_s, band_us, "--", color="gray", lw=0.8, label=f"+-{gate_sigma:g} sigma gate{off}")
    ax1.plot(t_s, -band_us, "--", color="gray", lw=0.8)
    ax2.plot(t_s[~rej], resid_us[~rej], ".", ms=3, label="residual (used pulses)")
    lims.append(1.5 * float(np.abs(resid_us[~rej] if (~rej).any() else resid_us).max()))
    for ax, y, lim in ((ax1, innov_us, lims[0]), (ax2, resid_us, lims[1])):
        lim = lim or 1.0
        ax.set_ylim(-lim, lim)
        if rej.any():
            ax.plot(t_s[rej], np.clip(y[rej], -lim, lim), "x", color="red", ms=8,
                    label=f"gate-rejected ({int(rej.sum())}, clipped to the axis)")
        for k, sec in enumerate(missed_seconds):
            ax.axvline(sec, color="gray", alpha=0.4, lw=1, label="second without pulse" if k == 0 else None)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    ax1.set_ylabel("innovation (µs)")
    ax2.set_ylabel("t_ns - map(t_dev_ns) (µs)")
    ax2.set_xlabel("main time (s)")
    fig.suptitle(f"clock sync QA: {sensor}\n{summary}", fontsize=10)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, metadata={"Software": None})
