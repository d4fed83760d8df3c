"""clock_sync cost: syncing a 10-minute recording's pulse streams, and event mapping throughput per strategy.

1. Pulse sync: a 600 s `sync` simulation (spurious edges, missed PPS; or `--run DIR`), decoded (or
   `--decoded DIR`), then `ClockSyncRun.fit_clocks` (pulse extraction, coded-PPS decode, Kalman + RTS for every
   sensor and the host clock, clock tables) and `map_streams` (every decoded table on the main clock), timed
   best-of-`--repeat`.
2. Events: a synthetic decoded CD stream of `--events` events over 606 s of sensor time (sorted t_us, random
   x/y/p, 1 M-row Parquet parts as decode writes them) and a fitted event-camera clock (600 pulses, 37 ppm, 5 µs
   jitter). Timed: reading the decoded batches alone; `iter_events_on_main` mapping on read; the stage's
   rewrite (map + zstd Parquet write); reading the rewritten stream through the same API. Both strategies'
   tables are compared for equality.

Usage: python bench/bench_clock_sync.py [--run DIR] [--decoded DIR] [--events 10000000] [--repeat 3]
(simulating 600 s takes about 2 minutes and decoding it 30 s: pass --run/--decoded to reuse them).

Measured (2-core shared CPU, 600 s sync recording, 1.0 M decoded table rows, 10 M synthetic events):
fit_clocks 0.21 s (IMU, 2 FLIR, Ouster, host; the event cameras could not be synced on the trigger-only
preset, see the report), fit + map every table 0.92 s; events: read decoded 38 M ev/s, map kernel 62 M ev/s,
on read 23 M ev/s, rewrite (stage, once) 5.9 M ev/s, read rewritten 17 M ev/s; 40 MB decoded vs 71 MB
rewritten.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

REPO_ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO_ROOT))

from pipeline.rig_bundle import load_rig  # noqa: E402
from pipeline.shards import ShardWriter, open_shards  # noqa: E402
from schemas.shards import EVENTS_CD, EVENTS_CD_MAIN  # noqa: E402
from schemas.units import NS_PER_S  # noqa: E402
from stages.clock_sync.api import iter_events_on_main  # noqa: E402
from stages.clock_sync.clock_store import MAX_EXTRAPOLATION_PARAM, main_clock, write_clock  # noqa: E402
from stages.clock_sync.config import ClockSyncParams  # noqa: E402
from stages.clock_sync.events_on_main import map_cd_batch  # noqa: E402
from stages.clock_sync.kalman import fit_clock_kind  # noqa: E402
from stages.clock_sync.stage import ClockSyncRun  # noqa: E402

SENSOR = "event_camera_0"


def _best(fn, repeat: int) -> tuple[float, Any]:
    best, out = float("inf"), None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def _dir_mb(path: Path) -> float:
    return sum(p.stat().st_size for p in path.rglob("*.parquet")) / 2**20


def pulse_sync(run: Path, decoded: Path, tmp: Path, repeat: int) -> dict[str, Any]:
    """Seconds for the clock fits and for mapping every table of a decoded recording."""
    src = open_shards(decoded, stage="decode")
    rig = load_rig(run / "rig")
    params = ClockSyncParams(qa_figures=False)

    def fit() -> ClockSyncRun:
        with ShardWriter(tmp / "fit", "clock_sync", {"bench": True}) as shards:
            job = ClockSyncRun(src, rig, params, shards)
            job.fit_clocks()
        return job

    def fit_and_map() -> ClockSyncRun:
        with ShardWriter(tmp / "all", "clock_sync", {"bench": True}) as shards:
            job = ClockSyncRun(src, rig, params, shards)
            job.fit_clocks()
            job.map_streams()
        return job

    t_fit, job = _best(fit, repeat)
    t_all, _ = _best(fit_and_map, repeat)
    pulses = {n: e.get("pulses_used", e.get("error", f"clock {e.get('clock')}")) for n, e in job.entries.items()}
    rows = sum(r["rows"] for s, r in src.streams.items() if r["kind"] == "parquet" and "/quarantine/" not in s)
    return {"recording_s": _duration_s(src), "fit_clocks_s": t_fit, "fit_and_map_tables_s": t_all,
            "decoded_rows": rows, "pulses_used": pulses, "errors": job.errors}


def _duration_s(src) -> float:
    span = src.streams["imu"]["info"]["log_time_ns"]
    return (span[1] - span[0]) / NS_PER_S


def _synthetic_clock(tmp: Path) -> Path:
    rng = np.random.default_rng(0)
    s = np.arange(600, dtype=np.int64)
    dev0 = 10_000_000_000
    d = dev0 + s * NS_PER_S + np.rint(s * NS_PER_S * 37e-6 + rng.normal(0, 5_000, s.size)).astype(np.int64)
    d = d // 1000 * 1000  # event pulses are whole µs
    fit = fit_clock_kind(d, s * NS_PER_S, "event")
    out = tmp / "synced_on_read"
    with ShardWriter(out, "clock_sync", {MAX_EXTRAPOLATION_PARAM: 10.0}) as shards:
        write_clock(shards, SENSOR, fit)
    return out


def _synthetic_events(tmp: Path, n: int) -> Path:
    rng = np.random.default_rng(1)
    out = tmp / "decoded_events"
    t0_us, t1_us = 10_000_000 - 3_000_000, 10_000_000 + 603_000_000
    with ShardWriter(out, "decode", {"bench": True}) as shards:
        writer = shards.table(f"{SENSOR}/cd", EVENTS_CD)
        edges = np.linspace(t0_us, t1_us, 11).astype(np.int64)
        for a, b in zip(edges[:-1], edges[1:], strict=True):
            k = n // 10
            writer.append({"t_us": np.sort(rng.integers(a, b, k)), "x": rng.integers(0, 640, k).astype(np.uint16),
                           "y": rng.integers(0, 480, k).astype(np.uint16), "p": rng.integers(0, 2, k).astype(np.uint8)})
    return out


def events(tmp: Path, n: int, repeat: int) -> dict[str, Any]:
    """Event mapping throughput (events/s) of both strategies, and their stored sizes."""
    decoded = _synthetic_events(tmp, n)
    on_read = _synthetic_clock(tmp)
    dec, syn = open_shards(decoded), open_shards(on_read)
    clock = main_clock(syn, SENSOR)
    n = dec.streams[f"{SENSOR}/cd"]["rows"]

    def read_only() -> int:
        return sum(b.num_rows for b in dec.iter_batches(f"{SENSOR}/cd", columns=["t_us", "x", "y", "p"]))

    def read_mapped(synced) -> pa.Table:
        return pa.Table.from_batches(list(iter_events_on_main(dec, synced, SENSOR)), schema=EVENTS_CD_MAIN)

    t_us = dec.read_table(f"{SENSOR}/cd", ["t_us"]).column("t_us").to_numpy()

    def kernel() -> None:
        clock.map(t_us * 1000)

    rewritten = tmp / "synced_rewrite"

    def rewrite() -> None:
        with ShardWriter(rewritten, "clock_sync", {MAX_EXTRAPOLATION_PARAM: 10.0}) as shards:
            write_clock(shards, SENSOR, clock.fit)
            writer = shards.table(f"{SENSOR}/cd", EVENTS_CD_MAIN)
            for batch in dec.iter_batches(f"{SENSOR}/cd", columns=["t_us", "x", "y", "p"]):
                writer.append(pa.Table.from_batches([map_cd_batch(batch, clock)[0]]))

    t_read, _ = _best(read_only, repeat)
    t_kernel, _ = _best(kernel, repeat)
    t_on_read, a = _best(lambda: read_mapped(syn), repeat)
    t_rewrite, _ = _best(rewrite, repeat)
    t_read_rewritten, b = _best(lambda: read_mapped(open_shards(rewritten)), repeat)
    return {
        "events": n,
        "read_decoded_ev_per_s": n / t_read,
        "map_kernel_ev_per_s": n / t_kernel,
        "on_read_ev_per_s": n / t_on_read,
        "rewrite_stage_ev_per_s": n / t_rewrite,
        "read_rewritten_ev_per_s": n / t_read_rewritten,
        "identical": bool(a.equals(b)),
        "decoded_mb": _dir_mb(decoded),
        "rewritten_mb": _dir_mb(rewritten / SENSOR),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", type=Path, help="a simulated 600 s sync recording (default: simulate one)")
    ap.add_argument("--decoded", type=Path, help="its decode output (default: decode it)")
    ap.add_argument("--events", type=int, default=10_000_000)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as td:
        tmp = Path(td)
        run = args.run
        if run is None:
            from stages.simulate.presets import get_preset
            from stages.simulate.run import simulate

            run = tmp / "run"
            simulate(get_preset("sync", 600.0), 0, ("spurious_edges", "missed_pps"), run)
        decoded = args.decoded
        if decoded is None:
            from stages.decode.params import DecodeParams
            from stages.decode.stage import run as decode

            decoded = tmp / "decoded"
            decode(DecodeParams(), {"bag": run / "bag", "rig": run / "rig", "metadata": None}, decoded)
        result = {"pulse_sync": pulse_sync(run, decoded, tmp, args.repeat),
                  "events": events(tmp, args.events, args.repeat)}
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
