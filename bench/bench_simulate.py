"""Simulator throughput: wall time, simulated seconds per wall second, bag size and rates, peak RSS.

Usage: python bench/bench_simulate.py [--presets mini:15,sync:1200] [--out /tmp/octo_bench_sim]
Each run happens in a fresh subprocess so that peak RSS is per run. There is no peer simulator producing the
same rig recording, so no ratio column.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

RUN = """
import json, resource, sys
from pathlib import Path
from stages.simulate.presets import get_preset
from stages.simulate.run import simulate
counts = simulate(get_preset(sys.argv[1], float(sys.argv[2])), 0, (), Path(sys.argv[3]))
print(json.dumps({"counts": counts, "peak_rss_kib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss}))
"""


def bench(preset: str, duration_s: float, out: Path) -> dict:
    """Run one simulation in a subprocess; returns timings, sizes and per-topic stats."""
    from pipeline.bags import BagReader

    if out.exists():
        subprocess.run(["rm", "-rf", str(out)], check=True)
    t0 = time.perf_counter()
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    proc = subprocess.run([sys.executable, "-c", RUN, preset, str(duration_s), str(out)], capture_output=True,
                          text=True, check=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    report = json.loads(proc.stdout.strip().splitlines()[-1])
    counts = report["counts"]
    with BagReader(out / "bag") as bag:
        stats = bag.scan_topics()
    return {"preset": preset, "duration_s": duration_s, "wall_s": wall, "cpu_s": after.ru_utime - before.ru_utime,
            "peak_rss_mib": report["peak_rss_kib"] / 1024, "messages": sum(counts.values()),
            "bag_mb": (out / "bag" / "bag.mcap").stat().st_size / 1e6, "stats": stats}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--presets", default="mini:15,sync:1200")
    parser.add_argument("--out", type=Path, default=Path("/tmp/octo_bench_sim"))
    args = parser.parse_args()
    rows = []
    for item in args.presets.split(","):
        name, dur = item.split(":")
        rows.append(bench(name, float(dur), args.out / name))
    print(f"{'preset':<6} {'sim s':>7} {'wall s':>8} {'sim s/wall s':>12} {'messages':>9} {'msg/s':>9} "
          f"{'bag MB':>8} {'peak RSS MiB':>12}")
    for r in rows:
        print(f"{r['preset']:<6} {r['duration_s']:>7.0f} {r['wall_s']:>8.1f} {r['duration_s'] / r['wall_s']:>12.2f} "
              f"{r['messages']:>9} {r['messages'] / r['wall_s']:>9.0f} {r['bag_mb']:>8.1f} {r['peak_rss_mib']:>12.0f}")
    for r in rows:
        print(f"\n{r['preset']} ({r['duration_s']:.0f} s): per topic")
        print(f"  {'topic':<34} {'count':>8} {'rate Hz':>9} {'MB':>8}")
        for s in r["stats"].values():
            span = (s.last_ns - s.first_ns) * 1e-9
            rate = (s.count - 1) / span if span > 0 else 0.0
            print(f"  {s.name:<34} {s.count:>8} {rate:>9.2f} {s.bytes / 1e6:>8.2f}")


if __name__ == "__main__":
    main()
