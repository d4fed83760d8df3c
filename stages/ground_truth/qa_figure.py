"""QA figures of the ground-truth labels: one PNG per (camera, figure frame), in the rectified camera.

Top row: our depth (log colour scale, m), the reference's depth (same scale) when given, and our flow (HSV wheel:
hue = direction, saturation = magnitude up to the frame's 90th percentile; the inset wheel is the key), over the
rectified left RGB frame (grayscale) for the RGB camera and over black for the event cameras. Bottom row, with
truth: the relative depth error |z - z*| / z* of ours and of the reference (0..5 %), and our flow's end-point error
(0..3 px) when the truth flow is given. Pixels without a value are transparent.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib import colormaps
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import LogNorm, Normalize, hsv_to_rgb
from matplotlib.figure import Figure
from matplotlib.ticker import FormatStrFormatter, LogLocator, NullFormatter
from scipy import ndimage

from pipeline.camera_geometry import RectifiedCamera, distort_normalized
from pipeline.errors import OctoError
from pipeline.shards import ShardWriter
from schemas.units import NS_PER_S
from stages.decode.api import DecodedVideo

REL_ERROR_MAX_PCT = 5.0
EPE_MAX_PX = 3.0
FLOW_FULL_PERCENTILE = 90
PANEL_IN = 4.0
DPI = 72


@dataclass(frozen=True)
class FigureFrame:
    """One camera's labels of one sample, for a figure.

    camera: the rectified camera (H, W = camera.height, camera.width); frame: the left RGB frame index; t_ns: its
    mid-exposure main time; depth_m: (H,W) float32 m, NaN = none; flow_px: (H,W,2) float32 px, NaN = none;
    reference_depth_m: (H,W) the reference method's depth or None; truth_depth_m: (H,W) truth depth (NaN or inf =
    none) or None; truth_flow_px: (H,W,2) truth flow over the same gap as flow_px (NaN = none) or None.
    """

    camera: RectifiedCamera
    frame: int
    t_ns: int
    depth_m: np.ndarray
    flow_px: np.ndarray
    reference_depth_m: np.ndarray | None = None
    truth_depth_m: np.ndarray | None = None
    truth_flow_px: np.ndarray | None = None


def rectify_image(image: np.ndarray, cam: RectifiedCamera) -> np.ndarray:
    """Raw (h,w) image -> (H,W) float32 in the rectified camera (bilinear; NaN where the ray leaves the image).

    Inverse mapping: the ray R^T K^-1 [u, v, 1] of each rectified pixel, distorted with plumb_bob (not in mode
    "none"), projected with the raw intrinsics."""
    v, u = np.mgrid[0:cam.height, 0:cam.width].astype(np.float64)
    rays = np.stack([u, v, np.ones_like(u)], axis=-1) @ (cam.rect_R_cam.T @ np.linalg.inv(cam.K)).T
    z = rays[..., 2]
    ahead = z > 1e-9
    x = np.where(ahead, rays[..., 0] / np.where(ahead, z, 1.0), 0.0)
    y = np.where(ahead, rays[..., 1] / np.where(ahead, z, 1.0), 0.0)
    m = cam.model
    if cam.mode != "none":
        x, y = distort_normalized(x, y, m.distortion)
    coords = [m.fy * y + m.cy, m.fx * x + m.cx]
    out = ndimage.map_coordinates(np.asarray(image, np.float32), coords, order=1, mode="constant", cval=np.nan)
    return np.where(ahead, out, np.nan).astype(np.float32)


def flow_rgba(flow_px: np.ndarray, scale: float | None = None) -> tuple[np.ndarray, float]:
    """(H,W,2) px -> (H,W,4) float RGBA colour wheel (alpha 0 where invalid), and the magnitude (px) at full
    saturation: `scale`, by default the FLOW_FULL_PERCENTILE-th percentile of the valid magnitudes."""
    ok = np.isfinite(flow_px).all(axis=-1)
    f = np.where(ok[..., None], flow_px, 0.0)
    mag = np.hypot(f[..., 0], f[..., 1])
    if scale is None:
        scale = max(float(np.percentile(mag[ok], FLOW_FULL_PERCENTILE)), 1e-6) if ok.any() else 1.0
    hue = (np.arctan2(f[..., 1], f[..., 0]) / (2 * np.pi)) % 1.0
    rgb = hsv_to_rgb(np.stack([hue, np.clip(mag / scale, 0.0, 1.0), np.ones_like(hue)], axis=-1))
    return np.concatenate([rgb, ok[..., None].astype(np.float64)], axis=-1), scale


def _depth_norm(*depths: np.ndarray | None) -> LogNorm:
    vals = np.concatenate([d[np.isfinite(d) & (d > 0)] for d in depths if d is not None])
    if vals.size == 0:
        return LogNorm(1.0, 100.0)
    lo, hi = np.percentile(vals, [2, 98])
    return LogNorm(float(lo), float(max(hi, lo * 1.01)))


def _rel_error_pct(depth_m: np.ndarray, truth_m: np.ndarray) -> np.ndarray:
    ok = np.isfinite(depth_m) & np.isfinite(truth_m) & (truth_m > 0)
    safe = np.where(ok, truth_m, 1.0)
    return np.where(ok, 100.0 * np.abs(depth_m - safe) / safe, np.nan)


def _show(fig: Figure, ax: Axes, values: np.ndarray, norm: Normalize, cmap: str, label: str,
          alpha: float = 1.0) -> None:
    colours = colormaps[cmap].with_extremes(bad=(0.0, 0.0, 0.0, 0.0))
    im = ax.imshow(np.ma.masked_invalid(values), cmap=colours, norm=norm, alpha=alpha, interpolation="nearest")
    bar = fig.colorbar(im, ax=ax, fraction=0.046, pad=0.02, label=label)
    if isinstance(norm, LogNorm):
        bar.ax.yaxis.set_major_locator(LogLocator(subs=(1.0, 2.0, 5.0)))
        bar.ax.yaxis.set_minor_formatter(NullFormatter())
    bar.ax.yaxis.set_major_formatter(FormatStrFormatter("%g"))


def _base(ax: Axes, underlay: np.ndarray | None, title: str) -> None:
    ax.set_facecolor("black")
    if underlay is not None:
        ax.imshow(np.ma.masked_invalid(underlay), cmap="gray", vmin=0, vmax=255, interpolation="nearest")
    ax.set_title(title, fontsize=9)
    ax.set_xticks([])
    ax.set_yticks([])


def _wheel(ax: Axes, n: int = 33) -> None:
    """The flow colour key: the colour of each flow vector (x right, y down) inside the unit disc."""
    g = np.linspace(-1.0, 1.0, n)
    vec = np.stack(np.meshgrid(g, g), axis=-1)
    rgba, _ = flow_rgba(np.where((np.hypot(vec[..., 0], vec[..., 1]) <= 1.0)[..., None], vec, np.nan), 1.0)
    ax.imshow(rgba, interpolation="nearest")
    ax.set_axis_off()


def _median(values: np.ndarray) -> float:
    ok = np.isfinite(values)
    return float(np.median(values[ok])) if ok.any() else float("nan")


def frame_figure(path: Path, f: FigureFrame, underlay: np.ndarray | None) -> None:
    """PNG at `path` for one FigureFrame (module docstring); underlay: (H,W) rectified grayscale or None."""
    H, W = f.camera.height, f.camera.width
    norm = _depth_norm(f.depth_m, f.reference_depth_m)
    overlay = 0.7 if underlay is not None else 1.0
    top = [("ours: depth (m)", f.depth_m)]
    if f.reference_depth_m is not None:
        top.append(("reference: depth (m)", f.reference_depth_m))
    bottom: list[tuple[str, np.ndarray, float, str]] = []
    if f.truth_depth_m is not None:
        for name, d in [("ours", f.depth_m), ("reference", f.reference_depth_m)]:
            if d is not None:
                err = _rel_error_pct(d, f.truth_depth_m)
                bottom.append((f"{name}: |z - z*| / z*, median {_median(err):.2f} %", err, REL_ERROR_MAX_PCT, "%"))
    if f.truth_flow_px is not None:
        epe = np.linalg.norm(f.flow_px - f.truth_flow_px, axis=-1)  # NaN where either is
        bottom.append((f"ours: flow end-point error, median {_median(epe):.2f} px", epe, EPE_MAX_PX, "px"))
    ncols = max(len(top) + 1, len(bottom))
    nrows = 2 if bottom else 1
    fig = Figure(figsize=(PANEL_IN * ncols, nrows * (PANEL_IN * H / W + 0.5)), dpi=DPI)
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, ncols, squeeze=False)
    for ax in axes.ravel():
        ax.set_axis_off()
    for ax, (title, depth) in zip(axes[0], top, strict=False):
        ax.set_axis_on()
        _base(ax, underlay, title)
        _show(fig, ax, depth, norm, "turbo_r", "depth (m)", overlay)
    rgba, scale = flow_rgba(f.flow_px)
    ax = axes[0, len(top)]
    ax.set_axis_on()
    _base(ax, underlay, f"ours: flow (full colour at {scale:.1f} px)")
    rgba[..., 3] *= overlay
    ax.imshow(rgba, interpolation="nearest")
    _wheel(ax.inset_axes((1.03, 0.3, 0.4, 0.4)))
    for ax, (title, values, vmax, unit) in zip(axes[1] if bottom else [], bottom, strict=False):
        ax.set_axis_on()
        _base(ax, None, title)
        _show(fig, ax, values, Normalize(0.0, vmax), "inferno", unit)
    fig.suptitle(f"{f.camera.name} frame {f.frame} (t = {f.t_ns / NS_PER_S:.3f} s)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, metadata={"Software": None})


def _underlays(writer: ShardWriter, frames: list[FigureFrame], decoded: Path,
               rgb_stream: str) -> dict[int, np.ndarray]:
    """Rectified grayscale left RGB frames by frame index (none, with a warning, when the video is unreadable)."""
    wanted = sorted({f.frame for f in frames if f.camera.name == rgb_stream})
    if not wanted:
        return {}
    cam = next(f.camera for f in frames if f.camera.name == rgb_stream)
    try:
        with DecodedVideo(decoded, rgb_stream, "gray") as video:
            return {i: rectify_image(video.frame(i), cam) for i in wanted if 0 <= i < len(video)}
    except (OctoError, OSError, ValueError) as err:
        writer.warn(f"ground_truth: QA figures without the {rgb_stream} image ({err})")
        return {}


def write_figures(writer: ShardWriter, stream: str, frames: list[FigureFrame], decoded: Path,
                  rgb_stream: str) -> dict[str, str]:
    """Write one figure per FigureFrame into `stream` of `writer`; returns {title: path relative to the output}
    (the manifest's qa.figures). `decoded`: the decode output holding `rgb_stream`'s video (the underlay)."""
    underlays = _underlays(writer, frames, decoded, rgb_stream)
    out: dict[str, str] = {}
    for f in frames:
        rel = f"{f.camera.name}_frame{f.frame:06d}.png"
        frame_figure(writer.add_file(stream, rel), f,
                     underlays.get(f.frame) if f.camera.name == rgb_stream else None)
        what = "depth, flow" + (", errors vs truth" if f.truth_depth_m is not None else "")
        out[f"ground truth: {f.camera.name} frame {f.frame}: {what}"] = f"{stream}/{rel}"
    return out
