"""Parameters of the events stage (`params.yaml: events`), loaded strictly by `pipeline.config`.

Every constant of the paper's event representation (appendix "Event camera representation" and the late-fusion
hyper-parameter table) is a field here, with the paper's value as its default: the denoising window (3x3 pixels,
1 ms), the leaky-integrator time constants and gains, the gamma and the per-channel normalisation. The channel
tuples must all have one entry per channel (`check_params`). This module imports nothing heavy: the stage
declaration (`stages.events`) and the CLI import it at start-up.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from pipeline.errors import ConfigError
from schemas.units import NS_PER_MS

_NO_CLI = {"cli": False}


@dataclass(frozen=True)
class EventsParams:
    """events parameters: units in the names, one docstring line per field saying what it tunes."""

    cameras: tuple[str, ...] = field(default=(), metadata=_NO_CLI)
    """Event cameras (rig sensor names) to process; empty: every `event_camera` of the rig."""

    # --- geometry --------------------------------------------------------------------------------------------
    rectify: Literal["auto", "stereo", "undistort", "none"] = "auto"
    """Pixel map: `auto` = stereo-rectify when the rig has two event cameras (left/right), else undistort."""
    undistort_iterations: int = field(default=20, metadata=_NO_CLI)
    """Newton iterations of the plumb_bob inverse (converges in about 4 for real lenses; the rest are checks)."""

    # --- denoise (background-activity filter, Delbruck 2008) -------------------------------------------------
    denoise: bool = True
    """Run the background-activity filter before the filter bank."""
    denoise_window_px: int = 3
    """Side of the square neighbourhood (odd, px) in which a supporting event must have fired."""
    denoise_window_ns: int = 1 * NS_PER_MS
    """An event survives when a neighbour fired at most this long (ns) before it (inclusive)."""
    denoise_space: Literal["rectified", "sensor"] = "rectified"
    """Pixel grid the filter runs on: `rectified` (the paper's order: rectify, then denoise) or raw `sensor`."""

    # --- filter bank (paper appendix) ------------------------------------------------------------------------
    tau_ms: tuple[float, ...] = (8.0, 18.0, 44.0)
    """Time constant (ms) of each leaky-integrator channel."""
    alpha: tuple[float, ...] = (0.0247, 0.01105, 0.00454)
    """Impulse gain of each channel (an event adds alpha * p, p in {-1, +1})."""
    gamma: tuple[float, ...] = (0.4, 0.5, 0.6)
    """Gamma of each channel, applied as an odd power sign(z) * |z| ** gamma."""
    norm: tuple[float, ...] = (0.5289, 0.3912, 0.2587)
    """Per-channel normalisation: the gamma-corrected value is divided by this."""

    # --- readout ---------------------------------------------------------------------------------------------
    readout: Literal["lidar", "rate"] = "lidar"
    """Sample times: `lidar` = per LiDAR scan, the mid-exposure time of the nearest left RGB frame; `rate`."""
    rate_hz: float = 10.0
    """Readout rate of `readout: rate` (grid k / rate_hz on the main clock, inside the event span)."""
    max_pair_gap_ns: int = 50 * NS_PER_MS
    """`readout: lidar`: a scan whose nearest left RGB frame is farther than this (ns) gets no sample (counted)."""
    frames_per_shard: int = field(default=64, metadata=_NO_CLI)
    """Frames per NPZ shard (`<camera>/bank/frames_NNNNNN.npz`)."""
    batch_rows: int = field(default=1 << 20, metadata=_NO_CLI)
    """Events read and processed per chunk (memory only: the output does not depend on it)."""

    # --- QA --------------------------------------------------------------------------------------------------
    qa_figures: bool = True
    """Write the QA figure (three channels beside the RGB frame at a few sample times) and the MP4 preview."""
    qa_samples: int = 4
    """Sample times shown in the QA figure."""
    preview_max_frames: int = 6000
    """Longest MP4 preview (frames at the left RGB rate, from the start; 60 s at 100 Hz)."""
    preview_range: float = 1.0
    """Preview / figure colour scale: a normalised value of +-this maps to full colour."""

    strict: bool = False
    """Exit 1 when a camera was skipped or a warning was recorded (always recorded in the manifest)."""

    @property
    def channels(self) -> int:
        """Number of filter-bank channels C."""
        return len(self.tau_ms)


def check_params(params: EventsParams, where: str = "params.yaml: section 'events'") -> None:
    """A ConfigError naming the field when the channel tuples disagree or a value is out of range."""
    c = len(params.tau_ms)
    if c == 0:
        raise ConfigError(f"{where}: tau_ms is empty; give one time constant per channel (the paper: [8, 18, 44])")
    for name in ("alpha", "gamma", "norm"):
        if len(getattr(params, name)) != c:
            raise ConfigError(
                f"{where}: {name} has {len(getattr(params, name))} values but tau_ms has {c}; "
                "give one value per channel"
            )
    if any(t <= 0 for t in params.tau_ms) or any(g <= 0 for g in params.gamma) or any(n <= 0 for n in params.norm):
        raise ConfigError(f"{where}: tau_ms, gamma and norm must be > 0 (got {params.tau_ms}, {params.gamma}, "
                          f"{params.norm})")
    if params.denoise_window_px < 1 or params.denoise_window_px % 2 == 0:
        raise ConfigError(f"{where}: denoise_window_px must be an odd number >= 1, got {params.denoise_window_px}")
    if params.denoise_window_ns < 0:
        raise ConfigError(f"{where}: denoise_window_ns must be >= 0, got {params.denoise_window_ns}")
    if params.readout == "rate" and params.rate_hz <= 0:
        raise ConfigError(f"{where}: rate_hz must be > 0 with readout: rate, got {params.rate_hz}")
    if params.frames_per_shard < 1 or params.batch_rows < 1:
        raise ConfigError(f"{where}: frames_per_shard and batch_rows must be >= 1")
