"""Event filter-bank stage kernels: throughput on one core vs `tonic` (the nearest PyPI time-surface library).

Kernels (stages/events):
- `bank update`: the 3-channel signed leaky-integrator update (FilterBank.update), all events in one call;
- `bank + readout 10 Hz`: the update plus a full-sensor readout and tone map every 100 ms of events;
- `denoise`: the 3x3 / 1 ms background-activity filter (BackgroundActivityFilter);
- `readout / tone`: one full-sensor readout (3 channels, float64) and its gamma / normalisation to float16.

tonic 1.7.0 (pip install tonic into the venv for this bench only; it is not a project dependency) on the same
events: `to_timesurface_numpy` (last-event exponential time surface, one channel per polarity, tau 8 ms, one
surface per 100 ms: the nearest thing it has to the bank + readout; on the first 2 s of events, since it keeps
every surface in memory) and `denoise_numpy` (4-neighbourhood, pure
Python; run on the first `--tonic-denoise-events` events only, ours on the same prefix for the ratio).

Event sets (time-sorted, int64 ns):
- `edges VGA`: 640x480 (the rig's SilkyEvCam), bars sweeping across the sensor plus 1 % uniform noise;
- `uniform VGA`: 640x480, pixels uniformly random (no locality: the cache-miss worst case);
- `EVT3 HD tiled`: the real 1280x720 fixture bag (../shared/fixtures/evt3_ros2_db3_hd_trigger, 82,469 events)
  decoded by the decode stage and repeated back to back in time, if present;
- `mini drive`: the simulated mini sequence's event truth (data/mini/raw/truth), if present.

Throughput is the best of `--repeat` runs after a warm-up (numba compile or cache load excluded); "peak MiB" is
the tracemalloc peak during one run beyond the input events (numpy state and outputs; tonic's surfaces), i.e. the
memory the kernel needs. The process is pinned to one CPU.

Usage: python bench/bench_events.py [--events 4000000] [--repeat 5]   (about a minute on 2 shared cores)
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
import tracemalloc
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

REPO_ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO_ROOT))

from schemas.units import NS_PER_MS, NS_PER_US  # noqa: E402
from stages.events.denoise import BackgroundActivityFilter  # noqa: E402
from stages.events.filter_bank import FilterBank, tone_map  # noqa: E402

TAU_NS = np.array([8.0, 18.0, 44.0]) * NS_PER_MS
ALPHA = (0.0247, 0.01105, 0.00454)
GAMMA, NORM = (0.4, 0.5, 0.6), (0.5289, 0.3912, 0.2587)
READOUT_NS = 100 * NS_PER_MS
FIXTURE = REPO_ROOT.parent / "shared" / "fixtures" / "evt3_ros2_db3_hd_trigger"
MINI_TRUTH = REPO_ROOT / "data" / "mini" / "raw" / "truth" / "event_camera_0" / "cd"

Events = dict[str, Any]  # t (N,) int64 ns, x, y (N,) uint16, p (N,) uint8, w, h


def edges(n: int, w: int = 640, h: int = 480, rate_hz: float = 4e6, seed: int = 0) -> Events:
    """Bars sweeping across the sensor (each event on a bar's edge, +-1 px jitter) plus 1 % uniform noise."""
    rng = np.random.default_rng(seed)
    t = np.sort(rng.integers(0, int(n / rate_hz * 1e9), n)).astype(np.int64)
    bar = rng.integers(0, 12, n)
    speed = (bar + 1) * 300.0  # px/s
    vertical = bar % 2 == 0
    pos = (speed * t / 1e9 + bar * 97) % np.where(vertical, w, h)
    along = rng.integers(0, np.where(vertical, h, w))
    jitter = rng.integers(-1, 2, n)
    x = np.where(vertical, pos + jitter, along)
    y = np.where(vertical, along, pos + jitter)
    noise = rng.random(n) < 0.01
    x = np.where(noise, rng.integers(0, w, n), np.clip(x, 0, w - 1)).astype(np.uint16)
    y = np.where(noise, rng.integers(0, h, n), np.clip(y, 0, h - 1)).astype(np.uint16)
    return {"t": t, "x": x, "y": y, "p": rng.integers(0, 2, n).astype(np.uint8), "w": w, "h": h}


def uniform(n: int, w: int = 640, h: int = 480, rate_hz: float = 4e6, seed: int = 1) -> Events:
    rng = np.random.default_rng(seed)
    t = np.sort(rng.integers(0, int(n / rate_hz * 1e9), n)).astype(np.int64)
    return {"t": t, "x": rng.integers(0, w, n).astype(np.uint16), "y": rng.integers(0, h, n).astype(np.uint16),
            "p": rng.integers(0, 2, n).astype(np.uint8), "w": w, "h": h}


def evt3_tiled(n: int) -> Events | None:
    if not FIXTURE.is_dir():
        return None
    from stages.decode.api import iter_cd_events
    from stages.decode.params import DecodeParams
    from stages.decode.stage import run

    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "decoded"
        run(DecodeParams(), {"bag": FIXTURE, "rig": None, "metadata": None}, out)
        cols: dict[str, list[np.ndarray]] = {"t_us": [], "x": [], "y": [], "p": []}
        for b in iter_cd_events(out, "event_camera.events"):
            for c in cols:
                cols[c].append(b.column(c).to_numpy())
    ev = {c: np.concatenate(v) for c, v in cols.items()}
    t = (ev["t_us"] - ev["t_us"][0]) * NS_PER_US
    span = int(t[-1]) + 1000
    reps = -(-n // t.size)
    tt = (t[None, :] + span * np.arange(reps)[:, None]).ravel()[:n]
    tile = [np.tile(ev[c], reps)[:n] for c in ("x", "y", "p")]
    return {"t": tt, "x": tile[0], "y": tile[1], "p": tile[2], "w": 1280, "h": 720}


def mini_drive(n: int) -> Events | None:
    if not MINI_TRUTH.is_dir():
        return None
    import pyarrow.parquet as pq

    t = pq.read_table(sorted(MINI_TRUTH.glob("part-*.parquet")), columns=["t_ns", "x", "y", "p"]).slice(0, n)
    return {"t": t["t_ns"].to_numpy(), "x": t["x"].to_numpy(), "y": t["y"].to_numpy(), "p": t["p"].to_numpy(),
            "w": 320, "h": 240}


def timed(fn: Callable[[], Any], repeat: int) -> tuple[float, float]:
    """(best seconds, tracemalloc peak MiB of one run), after a warm-up run."""
    fn()
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    tracemalloc.start()
    fn()
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return best, peak / 2**20


def ours_bank(ev: Events) -> Callable[[], Any]:
    pix = ev["y"].astype(np.int32) * ev["w"] + ev["x"].astype(np.int32)

    def run() -> None:
        FilterBank(ev["w"] * ev["h"], TAU_NS, ALPHA).update(ev["t"], pix, ev["p"])
    return run


def ours_bank_readout(ev: Events) -> Callable[[], Any]:
    pix = ev["y"].astype(np.int32) * ev["w"] + ev["x"].astype(np.int32)
    t = ev["t"]
    cuts = np.searchsorted(t, np.arange(int(t[0]) + READOUT_NS, int(t[-1]) + 1, READOUT_NS), side="right")

    def run() -> None:
        bank = FilterBank(ev["w"] * ev["h"], TAU_NS, ALPHA)
        pos = 0
        for k, cut in enumerate(cuts):
            bank.update(t[pos:cut], pix[pos:cut], ev["p"][pos:cut])
            tone_map(bank.readout(int(t[0]) + (k + 1) * READOUT_NS), GAMMA, NORM)
            pos = int(cut)
        bank.update(t[pos:], pix[pos:], ev["p"][pos:])
    return run


def ours_denoise(ev: Events, n: int | None = None) -> Callable[[], Any]:
    pix = (ev["y"].astype(np.int32) * ev["w"] + ev["x"].astype(np.int32))[:n]
    t = ev["t"][:n]

    def run() -> None:
        BackgroundActivityFilter(ev["w"], ev["h"])(t, pix)
    return run


def structured(ev: Events, n: int | None = None) -> np.ndarray:
    """tonic's event layout: x, y, t (µs, int64), p."""
    s = slice(0, n)
    arr = np.zeros(ev["t"][s].size, dtype=[("x", "<i8"), ("y", "<i8"), ("t", "<i8"), ("p", "<i8")])
    arr["x"], arr["y"], arr["p"] = ev["x"][s], ev["y"][s], ev["p"][s]
    arr["t"] = ev["t"][s] // NS_PER_US
    return arr


def tonic_timesurface(ev: Events) -> Callable[[], Any] | None:
    try:
        from tonic.functional import to_timesurface_numpy
    except ImportError:
        return None
    arr = structured(ev)

    def run() -> None:
        to_timesurface_numpy(arr, (ev["w"], ev["h"], 2), dt=READOUT_NS / NS_PER_US, tau=8_000.0)
    return run


def tonic_denoise(ev: Events, n: int) -> Callable[[], Any] | None:
    try:
        from tonic.functional import denoise_numpy
    except ImportError:
        return None
    arr = structured(ev, n)

    def run() -> None:
        denoise_numpy(arr, filter_time=1000)
    return run


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--events", type=int, default=4_000_000)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--tonic-denoise-events", type=int, default=100_000)
    args = ap.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    sets: list[tuple[str, Events | None]] = [
        ("edges VGA", edges(args.events)), ("uniform VGA", uniform(args.events)),
        ("EVT3 HD tiled", evt3_tiled(args.events)), ("mini drive", mini_drive(args.events))]
    header = (f"{'events':<14} {'kernel':<22} {'N':>9} {'ours Mev/s':>11} {'tonic Mev/s':>12} {'ratio':>7} "
              f"{'ours MiB':>9} {'tonic MiB':>10}")
    print(header)
    print("-" * len(header))
    for name, ev in sets:
        if ev is None:
            print(f"{name:<14} (not available)")
            continue
        n = int(ev["t"].size)
        # tonic keeps one full-sensor surface per 100 ms: compare on the events of the first 2 s only
        n_ts = min(n, int(np.searchsorted(ev["t"], ev["t"][0] + 2 * 10**9)))
        pre = {k: (v[:n_ts] if isinstance(v, np.ndarray) else v) for k, v in ev.items()}
        n_dn = min(n, args.tonic_denoise_events)
        rows: list[tuple[str, int, Callable[[], Any], Callable[[], Any] | None, int]] = [
            ("bank update", n, ours_bank(ev), None, args.repeat),
            ("denoise", n, ours_denoise(ev), None, args.repeat),
            ("bank + readout 10 Hz", n_ts, ours_bank_readout(pre), tonic_timesurface(pre), 1),
            ("denoise (tonic prefix)", n_dn, ours_denoise(ev, n_dn), tonic_denoise(ev, n_dn), 1),
        ]
        for kernel, count, ours, theirs, rep in rows:
            s, mib = timed(ours, args.repeat)
            line = f"{name:<14} {kernel:<22} {count:>9} {count / s / 1e6:>11.1f}"
            if theirs is not None:
                ts, tmib = timed(theirs, rep)
                line += f" {count / ts / 1e6:>12.2f} {ts / s:>6.1f}x {mib:>9.1f} {tmib:>10.1f}"
            else:
                line += f" {'':>12} {'':>7} {mib:>9.1f} {'':>10}"
            print(line, flush=True)
        bank = FilterBank(ev["w"] * ev["h"], TAU_NS, ALPHA)
        bank.update(ev["t"], ev["y"].astype(np.int32) * ev["w"] + ev["x"].astype(np.int32), ev["p"])
        q = int(ev["t"][-1])
        s_ro, _ = timed(lambda: bank.readout(q), args.repeat)  # noqa: B023
        z = bank.readout(q)
        s_tm, _ = timed(lambda: tone_map(z, GAMMA, NORM), args.repeat)  # noqa: B023
        print(f"{name:<14} {'readout / tone (ms)':<22} {ev['w'] * ev['h']:>9} {s_ro * 1e3:>8.1f} ms "
              f"{s_tm * 1e3:>8.1f} ms   (one {ev['w']}x{ev['h']}x3 frame)", flush=True)


if __name__ == "__main__":
    main()
