"""Ground-truth stage throughput and peak memory: our method vs the authors' reference method, same input, same run.

Each row is one `octo ground-truth` process (`--method ours` / `--method reference`) on one input, run without
`--truth` (no scoring, no reference comparison: only the labelling the method does) and with `--no-figure`:

- `mini`: the mini sequence (64x1024 LiDAR, 480x360 RGB, one 320x240 event camera; about 15 s): `data/mini` if it
  holds decoded + synced + odometry, else built under `--work` (`octo simulate --preset mini`, decode, clock-sync,
  odometry);
- `full`: the `full` preset (64x2048 LiDAR, 1920x1456 left RGB, two 640x480 event cameras) with
  `--no-camera-pixels` (frame timing topics kept, no video / CD events / depth truth: the stage takes the frame
  times from the camera metadata) for `--full-s` seconds
  (15 by default, as mini: at 12 s clock_sync finds only 9 coded PPS pulses per sensor, fewer than its
  min_pulses 10, and leaves the LiDAR unsynced, so odometry stops), then decode, clock-sync, odometry
  `--refine-passes 0` (this bench measures ground truth, not odometry);
- `mini long` (unless `--skip-long`): the mini preset with `--no-camera-pixels` for `--long-s` seconds (30 by
  default), `ours` only: the same resolutions as `mini` on twice the scans, to check that peak memory is bounded by
  the scan window rather than by the sequence length.

Columns: samples (frames labelled: one per LiDAR scan by default, manifest `streams.samples.info.samples`);
cameras (labelled cameras: the left RGB + every event camera); label s (the stage's own labelling time, manifest
`seconds.ours` or `seconds.reference`: scan loading, dynamic-point labelling, projection, flow; not start-up or
shard writing); wall s (the whole process); frames/s = samples / label s; cam-frames/s = samples * cameras /
label s; ours/ref = our frames/s over the reference's on the same input (> 1: ours is faster); peak MiB = the
stage process's peak RSS (`os.wait4` ru_maxrss of that child alone).

The inputs are cached under `--work` (default /tmp/bench_gt): a rerun skips every step whose output manifest is
there (a rebuilt step rebuilds the steps after it). Building `full` takes about 10-20 minutes of CPU; the ground
truth runs themselves a few minutes.

Usage: .venv/bin/python bench/bench_ground_truth.py [--work /tmp/bench_gt] [--skip-full] [--skip-long]
           [--full-s 15] [--long-s 30] [--mini data/mini]
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OCTO = str(Path(sys.executable).with_name("octo"))
STEPS = ("decoded", "synced", "odometry")


@dataclass
class Row:
    label: str
    method: str
    samples: int
    cameras: int
    sizes: str
    label_s: float
    wall_s: float
    peak_mib: float
    scans: int

    @property
    def fps(self) -> float:
        return self.samples / max(self.label_s, 1e-9)


def _run(cmd: list[str], log: Path) -> tuple[float, float]:
    """Run `cmd` (stdout + stderr to `log`); (wall s, peak RSS MiB of that process). Raises on failure."""
    t0 = time.perf_counter()
    with log.open("w") as fh:
        proc = subprocess.Popen(cmd, cwd=ROOT, stdout=fh, stderr=subprocess.STDOUT)
        _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode != 0:
        tail = "".join(log.read_text(errors="replace").splitlines(keepends=True)[-25:])
        raise RuntimeError(f"{' '.join(cmd)} exited {proc.returncode} (log {log}):\n{tail}")
    return wall, usage.ru_maxrss / 1024.0


def _done(d: Path) -> bool:
    return (d / "_manifest.json").is_file()


def _sequence_ready(seq: Path) -> bool:
    return all(_done(seq / s) for s in ("raw", *STEPS)) and (seq / "raw" / "rig").is_dir()


def build(seq: Path, simulate: list[str], odometry: list[str]) -> None:
    """Build `seq` (`seq/raw` from `octo simulate <simulate>`, then decode, clock-sync, odometry) where missing."""
    seq.mkdir(parents=True, exist_ok=True)
    rebuilt = False
    steps = [("raw", ["simulate", *simulate, "--out", str(seq / "raw")]), ("decoded", ["decode", str(seq)]),
             ("synced", ["clock-sync", str(seq)]), ("odometry", ["odometry", str(seq), *odometry])]
    for out, cmd in steps:
        if _done(seq / out) and not rebuilt:
            continue
        print(f"[build] octo {' '.join(cmd)}", file=sys.stderr, flush=True)
        wall, peak = _run([OCTO, *cmd], seq / f"{cmd[0]}.log")
        print(f"[build]   {wall:.0f} s, peak {peak:.0f} MiB", file=sys.stderr, flush=True)
        rebuilt = True


def ground_truth(label: str, seq: Path, method: str, out_root: Path) -> Row:
    """One `octo ground-truth` process (no truth, no figure) on `seq`; its row."""
    out = out_root / f"gt_{label.replace(' ', '_')}_{method}"
    shutil.rmtree(out, ignore_errors=True)
    cmd = [OCTO, "ground-truth", "--odometry", str(seq / "odometry"), "--synced", str(seq / "synced"),
           "--decoded", str(seq / "decoded"), "--rig", str(seq / "raw" / "rig"), "--method", method,
           "--no-figure", "--out", str(out)]
    print(f"[gt] {label} {method}", file=sys.stderr, flush=True)
    wall, peak = _run(cmd, out_root / f"gt_{label.replace(' ', '_')}_{method}.log")
    m = json.loads((out / "_manifest.json").read_text())
    info = m["streams"]["samples"]["info"]
    cams = {k[: -len("/frames")]: v["info"] for k, v in m["streams"].items() if k.endswith("/frames")}
    sizes = ",".join(f"{c['camera']['size_px'][0]}x{c['camera']['size_px'][1]}" for c in cams.values())
    return Row(label, method, int(info["samples"]), len(cams), sizes, float(info["seconds"][method]), wall, peak,
               _scan_count(seq))


def _scan_count(seq: Path) -> int:
    """Deskewed scans of the sequence's odometry output."""
    sys.path.insert(0, str(ROOT))
    from stages.odometry import api as odometry_api

    return int(odometry_api.scan_index(seq / "odometry").num_rows)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--work", type=Path, default=Path("/tmp/bench_gt"))
    ap.add_argument("--mini", type=Path, default=ROOT / "data" / "mini",
                    help="a built mini sequence (default data/mini; built under --work when incomplete)")
    ap.add_argument("--skip-full", action="store_true", help="only the mini inputs")
    ap.add_argument("--skip-long", action="store_true", help="no 'mini long' memory-bound run")
    ap.add_argument("--full-s", type=float, default=15.0)
    ap.add_argument("--long-s", type=float, default=30.0)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    work = args.work.resolve()
    work.mkdir(parents=True, exist_ok=True)

    mini = args.mini.resolve()
    if not _sequence_ready(mini):
        mini = work / "mini"
        build(mini, ["--preset", "mini", "--seed", str(args.seed)], [])
    inputs: list[tuple[str, Path, tuple[str, ...]]] = [("mini", mini, ("ours", "reference"))]
    if not args.skip_full:
        full = work / f"full_{args.full_s:g}s"
        build(full, ["--preset", "full", "--seed", str(args.seed), "--duration", str(args.full_s),
                     "--no-camera-pixels"], ["--refine-passes", "0"])
        inputs.append(("full", full, ("ours", "reference")))
    if not args.skip_long:
        long_seq = work / f"mini_{args.long_s:g}s"
        build(long_seq, ["--preset", "mini", "--seed", str(args.seed), "--duration", str(args.long_s),
                         "--no-camera-pixels"], ["--refine-passes", "0"])
        inputs.append(("mini long", long_seq, ("ours",)))

    rows: list[Row] = []
    failures: list[str] = []
    for label, seq, methods in inputs:
        for method in methods:
            try:
                rows.append(ground_truth(label, seq, method, work))
            except RuntimeError as exc:
                failures.append(f"{label} {method}: {exc}")
                print(failures[-1], file=sys.stderr)

    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    print(f"ground truth bench, {datetime.datetime.now().isoformat(timespec='seconds')}, {platform.node()}, "
          f"{platform.processor() or platform.machine()}, {cores} cores usable ({os.cpu_count()} logical), "
          f"python {platform.python_version()}")
    for label, seq, _ in inputs:
        print(f"  {label}: {seq}")
    head = (f"{'input':10} {'method':9} {'scans':>5} {'samples':>7} {'cams':>4} {'label s':>8} {'wall s':>7} "
            f"{'frames/s':>8} {'cam-fr/s':>8} {'ours/ref':>8} {'peak MiB':>8}  camera sizes")
    print(head)
    fps = {(r.label, r.method): r.fps for r in rows}
    for r in rows:
        ref = fps.get((r.label, "reference"))
        ratio = f"{fps[(r.label, 'ours')] / ref:8.2f}" if ref and (r.label, "ours") in fps else f"{'-':>8}"
        print(f"{r.label:10} {r.method:9} {r.scans:5d} {r.samples:7d} {r.cameras:4d} {r.label_s:8.1f} "
              f"{r.wall_s:7.1f} {r.fps:8.2f} {r.fps * r.cameras:8.2f} {ratio} {r.peak_mib:8.0f}  {r.sizes}")
    print("ours/ref: our frames/s over the reference's on the same input (> 1: ours faster). Scans held at once: "
          "at most 2*max(window_scans, reference_window, mask_window_scans) + 2*dynamic_window_scans + 1 "
          "(81 with the defaults 30/30/1/10), plus one odometry chunk being read.")
    for f in failures:
        print(f"FAILED {f}")
    return 1 if failures else 0


if __name__ == "__main__":
    raise SystemExit(main())
