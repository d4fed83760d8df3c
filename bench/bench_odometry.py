"""Odometry throughput: our stage's per-scan work vs kiss-icp's own pipeline on the same scans, in the same run.

Variants (each in its own child process, so kiss-icp's process-wide thread count and the peak RSS are its own):
- `kiss-icp own`: `KissICP(load_config(None))` (voxel 1.0, its deskew from per-point times normalised per scan,
  min range 1 m, max 100 m), `register_frame(points, times)` per scan: what kiss-icp's Python pipeline does;
- `stage first pass`: our kiss-icp backend (stage-side deskew on main-clock times, seeded motion, stage params);
- `stage refine pass`: one offline refinement pass (local map of +-5 scans, point-to-plane, 0.25 m voxels);
- `stage points`: decoded scan -> XYZ + per-point times (reading the NPZ, XYZLut, crop), per scan.

Scans: a decoded + clock-synced sequence directory (`<seq>/decoded`, `<seq>/synced`): 64x1024 from the mini
sequence (`data/mini`, `make data` builds it); 64x2048 from `--seq2048 DIR` if such a recording is given (the
`full` preset renders one). Points are read once before timing; timing is per scan over `--scans` scans after
the first (the first registration has an empty map). "peak MiB" is the child's peak RSS (ru_maxrss), which
includes the loaded scans. Threads: 1 per process (the stage's default).

Usage: .venv/bin/python bench/bench_odometry.py [--seq data/mini] [--seq2048 DIR] [--scans 60]
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import resource
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _load(seq: Path, n: int) -> tuple[Any, Any, list[Any]]:
    from stages.odometry.params import OdometryParams
    from stages.odometry.stage import open_inputs

    p = OdometryParams()
    job = open_inputs(p, {"decoded": seq / "decoded", "synced": seq / "synced", "rig": seq / "raw" / "rig"})
    pts = [job.points(s, p) for s in job.scans[:n]]
    return p, job, pts


def _child(variant: str, seq: Path, n: int, q: Any) -> None:
    import numpy as np

    p, job, pts = _load(seq, n)
    t0 = time.perf_counter()
    if variant == "points":
        for s in job.scans[:n]:
            job.points(s, p)
        per = (time.perf_counter() - t0) / n
    elif variant == "kiss_own":
        from kiss_icp.config import load_config
        from kiss_icp.kiss_icp import KissICP

        cfg = load_config(None)
        cfg.data.min_range, cfg.data.max_range = p.min_range_m, p.max_range_m
        cfg.registration.max_num_threads = p.threads
        odo = KissICP(cfg)
        times = [(x.t_ns - x.t_ns.min()).astype(np.float64) * 1e-9 for x in pts]
        odo.register_frame(pts[0].xyz, times[0])
        t0 = time.perf_counter()
        for x, t in zip(pts[1:], times[1:], strict=True):
            odo.register_frame(x.xyz, t)
        per = (time.perf_counter() - t0) / (n - 1)
    elif variant == "first_pass":
        from stages.odometry.backends import BackendContext, make_backend

        backend = make_backend(p, BackendContext(job.body_T_lidar, job.body_T_imu, job.imu, np.zeros(6), 0.1))
        backend.register(pts[0])
        t0 = time.perf_counter()
        for x in pts[1:]:
            backend.register(x)
        per = (time.perf_counter() - t0) / (n - 1)
    else:  # refine
        from stages.odometry.backends import BackendContext, make_backend
        from stages.odometry.refine import refine_pass

        backend = make_backend(p, BackendContext(job.body_T_lidar, job.body_T_imu, job.imu, np.zeros(6), 0.1))
        poses = np.asarray([backend.register(x) for x in pts])
        t_ref = np.asarray([x.t_ref_ns for x in pts], np.int64)
        t0 = time.perf_counter()
        refine_pass(t_ref, poses, lambda i: pts[i], job.body_T_lidar, p.refine_window, p.refine_voxel_m,
                    p.refine_max_corr_m, p.refine_iterations)
        per = (time.perf_counter() - t0) / n
    q.put((per, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0, int(np.mean([x.xyz.shape[0]
                                                                                          for x in pts]))))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seq", type=Path, default=ROOT / "data" / "mini")
    ap.add_argument("--seq2048", type=Path, default=None)
    ap.add_argument("--scans", type=int, default=60)
    args = ap.parse_args()
    seqs = [("64x1024", args.seq)] + ([("64x2048", args.seq2048)] if args.seq2048 else [])
    ctx = mp.get_context("spawn")
    rows = []
    for label, seq in seqs:
        if not (seq / "synced" / "_manifest.json").is_file():
            print(f"{label}: {seq} has no decoded + synced sequence; skipped", file=sys.stderr)
            continue
        for variant, name in (("kiss_own", "kiss-icp own"), ("first_pass", "stage first pass"),
                              ("refine", "stage refine pass"), ("points", "stage points")):
            q = ctx.Queue()
            proc = ctx.Process(target=_child, args=(variant, seq, args.scans, q))
            proc.start()
            per, peak, npts = q.get()
            proc.join()
            rows.append((label, name, npts, 1.0 / per, 1e3 * per, peak))
    print(f"{'scan':8} {'variant':20} {'points/scan':>11} {'scans/s':>8} {'ms/scan':>8} {'peak MiB':>9}")
    for r in rows:
        print(f"{r[0]:8} {r[1]:20} {r[2]:11d} {r[3]:8.1f} {r[4]:8.1f} {r[5]:9.0f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
