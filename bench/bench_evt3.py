"""EVT3 decode throughput: our numba `Evt3Decoder` vs the `evt3` PyPI (Rust) decoder on the same bytes.

Data sets:
- synthetic: ~5 M CD events at 1280x720 written by our encoder at ~4.8 Mev/s (runs along rows, so
  VECT_12/VECT_8 words occur; TIME_HIGH every 16 us), 2000 triggers, starting at 16.4 s so it crosses the
  2^24 us roll-over; ROS packets cut every 1 ms of sensor time.
- fixture: the real IMX636 ROS 2 bag in ../shared/fixtures/evt3_ros2_db3_hd_trigger (105 EventPackets,
  82,469 events, many TIME_HIGH/OTHERS words), if present.

Timing: both decoders are warmed up (numba compile or cache load excluded) and timed in one process,
alternating ours/evt3 within every repetition (each goes first as often), on (a) the whole stream in one call
and (b) its packets fed in order to one stateful decoder. Mev/s and MB/s are from the best repetition; "vs
evt3" is the median over repetitions of evt3's time / ours in that repetition, which cancels the host's load
drifting between repetitions (timing each decoder in its own process minutes apart swung ratios by +-25 %). Memory:
each decoder then runs once more in its own subprocess, so `ru_maxrss` is its own peak; "+decode MiB" is
the peak RSS growth there.

Usage: python bench/bench_evt3.py [--events 5000000] [--repeat 15]   (about 40 s on 2 cores)
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

REPO_ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO_ROOT))

from stages.simulate.evt3_encoder import encode_evt3, split_packets, word_times_us  # noqa: E402

WIDTH, HEIGHT = 1280, 720
RATE_EV_PER_S = 4.8e6
T0_US = 16_400_000
PACKET_SLICE_US = 1_000
FIXTURE = REPO_ROOT.parent / "shared" / "fixtures" / "evt3_ros2_db3_hd_trigger"
EVENT_PACKET_MSG = REPO_ROOT / "schemas" / "msg" / "event_camera_msgs" / "msg" / "EventPacket.msg"


def synthetic_events(n_events: int, seed: int = 0, t0_us: int = T0_US, width: int = WIDTH, height: int = HEIGHT,
                     rate_ev_per_s: float = RATE_EV_PER_S) -> tuple[np.ndarray, ...]:
    """~n_events time-sorted CD events in row runs from t0_us at rate_ev_per_s (t_us, x, y, p) plus 2000
    triggers over the same span (t_us, edge, id)."""
    rng = np.random.default_rng(seed)
    n_bursts = int(n_events / 2.86)  # mean run length of the geometric(0.35) runs below
    t1_us = t0_us + int(n_events / rate_ev_per_s * 1e6)
    t_b = np.sort(rng.integers(t0_us, t1_us, n_bursts))
    length = rng.geometric(0.35, n_bursts)
    burst = np.repeat(np.arange(n_bursts), length)
    cum = np.cumsum(rng.integers(1, 4, burst.size))
    first = np.repeat(np.cumsum(length) - length, length)
    x = rng.integers(0, width - 40, n_bursts)[burst] + cum - cum[first]
    keep = x < width
    t = t_b[burst][keep]
    y = rng.integers(0, height, n_bursts)[burst][keep].astype(np.uint16)
    p = rng.integers(0, 2, n_bursts)[burst][keep].astype(np.uint8)
    tt = np.sort(rng.integers(t0_us, t1_us, 2000))
    return t, x[keep].astype(np.uint16), y, p, tt, rng.integers(0, 2, 2000), rng.integers(0, 16, 2000)


def _prepare_synthetic(path: str, n_events: int) -> dict:
    t, x, y, p, tt, te, ti = synthetic_events(n_events)
    t0 = time.perf_counter()
    words = encode_evt3(t, x, y, p, tt, te, ti)
    enc_s = time.perf_counter() - t0
    words.tofile(path)
    sizes = [pk.size for pk in split_packets(words, word_times_us(words), PACKET_SLICE_US)]
    np.save(path + ".cuts.npy", np.concatenate([[0], np.cumsum(sizes)]))
    return dict(n_cd=int(t.size), nbytes=words.nbytes, enc_s=enc_s)


def _prepare_fixture(path: str) -> dict:
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    store.register(get_types_from_msg(EVENT_PACKET_MSG.read_text(), "event_camera_msgs/msg/EventPacket"))
    packets = []
    with AnyReader([FIXTURE], default_typestore=store) as reader:
        for conn, _, raw in reader.messages():
            msg: Any = reader.deserialize(raw, conn.msgtype)
            packets.append(bytes(msg.events))
    Path(path).write_bytes(b"".join(packets))
    np.save(path + ".cuts.npy", np.concatenate([[0], np.cumsum([len(pk) // 2 for pk in packets])]))
    return dict(n_cd=82_469, nbytes=sum(len(pk) for pk in packets))


def _decode_ours(packets: list[bytes]) -> int:
    from stages.decode.codecs.evt3 import Evt3Decoder

    dec = Evt3Decoder(WIDTH, HEIGHT)
    chunks = [dec.feed(pk) for pk in packets]
    chunks.append(dec.flush())
    return sum(int(c.x.sum(dtype=np.int64)) for c in chunks)


def _decode_evt3(packets: list[bytes]) -> int:
    import evt3

    if len(packets) == 1:
        return int(evt3.decode_bytes(packets[0], WIDTH, HEIGHT).x.sum(dtype=np.int64))
    dec = evt3.Decoder(WIDTH, HEIGHT)
    chunks = [dec.feed(pk) for pk in packets]
    return sum(int(c.x.sum(dtype=np.int64)) for c in chunks)


def _packets(path: str, mode: str) -> list[bytes]:
    raw = Path(path).read_bytes()
    if mode == "buffer":
        return [raw]
    cuts = np.load(path + ".cuts.npy") * 2
    return [raw[a:b] for a, b in zip(cuts[:-1], cuts[1:], strict=True)]


_RUNS = {"ours": _decode_ours, "evt3": _decode_evt3}


def _time_worker(path: str, repeat: int) -> dict:
    """Per (decoder, mode): best-of-`repeat` seconds, and the per-repetition times (the decoders alternate
    within each repetition, so one repetition's pair saw the same machine load)."""
    inputs = {mode: _packets(path, mode) for mode in ("buffer", "packets")}
    for run in _RUNS.values():
        run([inputs["buffer"][0][:20_000]])  # warm-up: numba compile or cache load, first-call costs
    times: dict[str, list[float]] = {}
    checks: dict[str, int] = {}
    order = list(_RUNS.items())
    for _ in range(repeat):
        order.reverse()  # each decoder goes first (input cold in the cache) as often as second
        for mode, packets in inputs.items():
            for decoder, run in order:
                t0 = time.perf_counter()
                checks[f"{decoder}/{mode}"] = run(packets)
                times.setdefault(f"{decoder}/{mode}", []).append(time.perf_counter() - t0)
    n_packets = {mode: len(p) for mode, p in inputs.items()}
    return dict(times_s=times, check=checks, n_packets=n_packets)


def _memory_worker(decoder: str, mode: str, path: str) -> dict:
    packets = _packets(path, mode)
    run = _RUNS[decoder]
    run([packets[0][:20_000]])
    base_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    run(packets)
    return dict(base_kb=base_kb, peak_kb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)


def _run_json(args: list[str]) -> dict:
    env = dict(os.environ, PYTHONPATH=str(REPO_ROOT))
    cmd = [sys.executable, __file__, *args]
    return json.loads(subprocess.run(cmd, check=True, capture_output=True, text=True, env=env).stdout)


def _table(name: str, meta: dict, path: str, repeat: int) -> None:
    n_cd, mb = meta["n_cd"], meta["nbytes"] / 1e6
    timing = _run_json(["--repeat", str(repeat), "--time", path])
    print(f"\n{name}: {n_cd:,} CD events, {mb:.2f} MB ({meta['nbytes'] / n_cd:.2f} B/event)")
    head = ("decoder", "input", "Mev/s", "MB/s", "vs evt3", "peak RSS MiB", "+decode MiB")
    print(f"{head[0]:<8} {head[1]:<20} {head[2]:>7} {head[3]:>7} {head[4]:>8} {head[5]:>13} {head[6]:>12}")
    for mode in ("buffer", "packets"):
        theirs = np.array(timing["times_s"][f"evt3/{mode}"])
        for decoder in _RUNS:
            mem = _run_json(["--memory", decoder, mode, path])
            times = np.array(timing["times_s"][f"{decoder}/{mode}"])
            label = "1 buffer" if mode == "buffer" else f"{timing['n_packets'][mode]} packets"
            print(
                f"{decoder:<8} {label:<20} {n_cd / times.min() / 1e6:7.1f} {mb / times.min():7.1f} "
                f"{np.median(theirs / times):8.2f} {mem['peak_kb'] / 1024:13.0f} "
                f"{(mem['peak_kb'] - mem['base_kb']) / 1024:12.0f}"
            )
    if len(set(timing["check"].values())) != 1:
        sums = ", ".join(f"{k}={v}" for k, v in timing["check"].items())
        raise SystemExit(f"decoders disagree on sum(x): {sums}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--events", type=int, default=5_000_000)
    ap.add_argument("--repeat", type=int, default=15)
    ap.add_argument("--prepare", nargs=2, metavar=("DATASET", "FILE"), help=argparse.SUPPRESS)
    ap.add_argument("--time", metavar="FILE", help=argparse.SUPPRESS)
    ap.add_argument("--memory", nargs=3, metavar=("DECODER", "MODE", "FILE"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.prepare:
        dataset, path = args.prepare
        meta = _prepare_synthetic(path, args.events) if dataset == "synthetic" else _prepare_fixture(path)
        print(json.dumps(meta))
        return
    if args.time:
        print(json.dumps(_time_worker(args.time, args.repeat)))
        return
    if args.memory:
        print(json.dumps(_memory_worker(*args.memory)))
        return

    with tempfile.TemporaryDirectory() as tmp:
        path = str(Path(tmp) / "synthetic.evt3")
        meta = _run_json(["--events", str(args.events), "--prepare", "synthetic", path])
        print(f"encode_evt3: {meta['n_cd']:,} events in {meta['enc_s']:.2f} s "
              f"({meta['n_cd'] / meta['enc_s'] / 1e6:.1f} Mev/s)")  # fmt: skip
        _table(f"synthetic 1280x720, packets of {PACKET_SLICE_US} us", meta, path, args.repeat)
        if FIXTURE.is_dir():
            path = str(Path(tmp) / "fixture.evt3")
            meta = _run_json(["--prepare", "fixture", path])
            _table("real fixture evt3_ros2_db3_hd_trigger, bag packets", meta, path, 4 * args.repeat)
    print("\nall runs of a data set agree on sum(x)")


if __name__ == "__main__":
    main()
