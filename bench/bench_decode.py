"""Decode-stage throughput and memory on simulated bags (2-core friendly).

What it measures (each end-to-end run in its own subprocess, so its peak RSS is that run's alone; "wall" is the
stage's `run` call, after the imports, so numba's first-call target set-up and pyarrow's pandas import count):

- `stages.decode.stage.run` on `sync` bags of 30 s and 60 s (all sync topics: event trigger packets, FLIR meta,
  VectorNav, Ouster time status, GPS, CAN): wall time, bag MB/s, peak PSS -- the memory-bound check (it must not grow
  with the recording's length);
- the decode of a `mini` bag (`--mini DIR`, e.g. data/mini/raw, the 15 s `make run` recording; else an 8 s one is
  simulated), in one process and in two (`OCTO_DECODE_PROCESSES`), beside a raw rosbags pass over the same bag
  (`AnyReader.messages()`, no deserialisation: the issue's peer) and our raw pass (`BagReader.messages(raw=True)`,
  its MCAP chunk reader), each in a fresh subprocess: walls, CPU and peak PSS (children included; PSS sampled at
  10 Hz in one more decode of each kind, since the sampler's /proc reads slow a 2-core decode) and the ratio to
  the rosbags pass (the issue's bound: decode within 3x);
- `--full60 DIR`: a 60 s full-rate recording, measured the same way, with the real-time factor (recording
  seconds per wall second; the bound: at least 2x). DIR is `octo simulate --preset full --duration 60
  --no-camera-pixels` output (Ouster 64x2048 at 10 Hz, VectorNav IMU 400 Hz, GPS, CAN, FLIR meta, event trigger
  packets; about 3.5 min to simulate), whose two 640x480 event streams this bench rewrites with CD events at
  `--cd-rate` per camera (default 1 Mev/s, an assumed daytime driving rate for a VGA sensor; run-length rows as
  in bench_evt3) beside the recording's own triggers, in 1 ms packets, every other message copied raw;
- on the mini bag's packets: EVT3 decode Mev/s of our `Evt3Decoder` beside the `evt3` PyPI decoder on the same
  packets (best of `--repeat`, warm), and LiDAR scans/s of `OusterScanDecoder` alone;
- our pcap reader beside ouster-sdk's `PcapPacketSource` on the OS2-128 fixture repeated 50x, whole datagrams and
  fragmented at MTU 1500 (MB/s; `--pcap-only` runs just this).

Usage: python bench/bench_decode.py [--mini DIR] [--full60 DIR] [--cd-rate 1e6] [--repeat 3] [--pcap-only]
`octo simulate --preset mini --duration 8 --seed 0 --out DIR` makes a mini DIR (about 1.5 min on 2 cores).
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
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

REPO_ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO_ROOT))

from rosbags.highlevel import AnyReader  # noqa: E402

from pipeline.bags import BagReader  # noqa: E402
from stages.decode.parallel import PROCESSES_ENV  # noqa: E402


def _bag_bytes(bag: Path) -> int:
    return sum(p.stat().st_size for p in bag.iterdir() if p.is_file())


def _peak_rss_mb() -> float:
    """This process's peak RSS (VmHWM; ru_maxrss would include the parent's RSS inherited at fork)."""
    status = Path("/proc/self/status")
    if status.is_file():
        for line in status.read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _cpu_s() -> float:
    """CPU seconds (user + system) of this process and of its waited-for children (decode's forked processes)."""
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


class _PssPeak:
    """Peak PSS (MB) of this process plus its children, sampled every `interval_s` on a thread: the decode's
    forked children share pages with it copy-on-write, which their RSS would count twice."""

    def __init__(self, interval_s: float = 0.1) -> None:
        import threading

        import psutil

        self._me, self._psutil = psutil.Process(), psutil
        self.peak_mb = 0.0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(interval_s,), daemon=True)
        self._thread.start()

    def _run(self, interval_s: float) -> None:
        while not self._stop.wait(interval_s):
            total = 0
            for proc in [self._me, *self._me.children()]:
                try:
                    total += proc.memory_full_info().pss
                except self._psutil.Error:  # a child that just ended
                    continue
            self.peak_mb = max(self.peak_mb, total / 1e6)

    def stop(self) -> float:
        self._stop.set()
        self._thread.join()
        return self.peak_mb


def _worker_decode(bag: str, rig: str, out: str, sample_pss: bool) -> None:
    """One decode; with `sample_pss` its peak PSS too (the sampler's reads of /proc cost the decode CPU, about
    10 % of a 2-core mini decode, so timed runs go without it)."""
    from stages.decode.params import DecodeParams
    from stages.decode.stage import run

    memory = _PssPeak() if sample_pss else None
    t0, c0 = time.perf_counter(), _cpu_s()
    rc = run(DecodeParams(), {"bag": Path(bag), "rig": Path(rig), "metadata": None}, Path(out))
    wall = time.perf_counter() - t0
    print(json.dumps({"rc": rc, "wall_s": wall, "cpu_s": _cpu_s() - c0, "maxrss_mb": _peak_rss_mb(),
                      "pss_mb": memory.stop() if memory else None}))


def _worker_raw_read(bag: str, ours: bool) -> None:
    """A raw pass: rosbags' AnyReader (the issue's peer), or our BagReader (its MCAP chunk reader)."""
    t0, c0 = time.perf_counter(), _cpu_s()
    if ours:
        with BagReader(Path(bag)) as reader:
            n = sum(1 for _ in reader.messages(raw=True))
    else:
        with AnyReader([Path(bag)]) as any_reader:
            n = sum(1 for _ in any_reader.messages())
    print(json.dumps({"messages": n, "wall_s": time.perf_counter() - t0, "cpu_s": _cpu_s() - c0,
                      "maxrss_mb": _peak_rss_mb()}))


def _subprocess(*args: str, env: dict[str, str] | None = None) -> dict:
    result = subprocess.run([sys.executable, __file__, *args], check=True, capture_output=True, text=True,
                            env=None if env is None else os.environ | env)
    return json.loads(result.stdout.strip().splitlines()[-1])


def _decode_subprocess(sim_dir: Path, out: Path, processes: int | None = None, sample_pss: bool = False) -> dict:
    env = None if processes is None else {PROCESSES_ENV: str(processes)}
    flag = ["--pss"] if sample_pss else []
    return _subprocess("--worker", str(sim_dir / "bag"), str(sim_dir / "rig"), str(out), *flag, env=env)


def _peak_pss_mb(sim_dir: Path, out: Path, processes: int | None = None) -> float:
    """Peak PSS of one more decode, with the sampler on (timed decodes run without it)."""
    return _decode_subprocess(sim_dir, out, processes, sample_pss=True)["pss_mb"]


def _timed_and_peak(sim_dir: Path, out: Path, processes: int | None = None) -> dict:
    """A timed decode (no PSS sampler) with the peak PSS of a second, sampled, decode."""
    return _decode_subprocess(sim_dir, out, processes) | {"pss_mb": _peak_pss_mb(sim_dir, out, processes)}


def _decode_beside_raw(name: str, sim_dir: Path, out: Path, duration_s: float | None = None,
                       pairs: int = 1) -> list[tuple[str, str]]:
    """Rows: a raw rosbags pass over `sim_dir`'s bag, our raw pass, and its decode in one and in two processes,
    each in a fresh subprocess, `pairs` rounds alternating; best walls, and the median of the per-round ratios
    (the host's load drifts between rounds). Decode rounds are timed without the PSS sampler; the peak PSS comes
    from one more, sampled, decode of each kind."""
    kinds = {"rosbags raw read": lambda: _subprocess("--raw-worker", str(sim_dir / "bag")),
             "our raw read": lambda: _subprocess("--raw-worker", str(sim_dir / "bag"), "--ours"),
             "decode, 1 process": lambda: _decode_subprocess(sim_dir, out, 1),
             "decode, 2 processes": lambda: _decode_subprocess(sim_dir, out, 2)}
    runs: list[dict[str, dict]] = []
    for k in range(pairs):
        order = list(kinds) if k % 2 == 0 else list(reversed(kinds))
        runs.append({kind: kinds[kind]() for kind in order})
    peak_pss = {kind: _peak_pss_mb(sim_dir, out, int(kind.split()[1])) for kind in kinds if kind.startswith("decode")}
    mb = _bag_bytes(sim_dir / "bag") / 1e6
    manifest = json.loads((out / "_manifest.json").read_text())
    streams = manifest["streams"]
    n_cd = sum(r["counts"].get("cd_events", 0) for r in streams.values())
    scans = sum(r["counts"].get("scans", 0) for r in streams.values())
    rows = []
    for kind in kinds:
        best = min((r[kind] for r in runs), key=lambda r: r["wall_s"])
        text = f"{best['wall_s']:.2f} s (CPU {best['cpu_s']:.2f} s), {mb / best['wall_s']:.0f} MB/s"
        if "messages" in best:
            rows.append((f"{kind}, {name} ({mb:.0f} MB, {best['messages']} messages)", text))
            continue
        text += (f", peak PSS {peak_pss[kind]:.0f} MB (parent's RSS {best['maxrss_mb']:.0f} MB), "
                 f"{scans / best['wall_s']:.0f} scans/s and "
                 f"{n_cd / best['wall_s'] / 1e6:.2f} Mev/s end to end")
        rows.append((f"{kind}, {name}", text))
        ratio = float(np.median([r[kind]["wall_s"] / r["rosbags raw read"]["wall_s"] for r in runs]))
        rows.append((f"{kind} / rosbags raw read, {name} (median of {pairs})", f"{ratio:.2f}x"))
        if duration_s is not None:
            rows.append((f"{kind}: real-time factor, {name}",
                         f"{duration_s / best['wall_s']:.2f}x ({duration_s:.0f} s recording)"))
    return rows


def _simulate(preset: str, duration_s: float, out: Path) -> Path:
    from stages.simulate.presets import get_preset
    from stages.simulate.run import simulate

    simulate(get_preset(preset, duration_s), 0, (), out)
    return out


def _best(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def _packets(bag: Path, topic: str, key: str) -> list[bytes]:
    """Payloads of `topic` in sensor order (`key` field: seq) or record order (key '')."""
    rows = []
    with BagReader(bag) as reader:
        for i, msg in enumerate(reader.messages([topic], raw=False)):
            data = msg.data.events if key else msg.data.buf
            rows.append((int(getattr(msg.data, key)) if key else i, np.asarray(data).tobytes()))
    return [p for _, p in sorted(rows)]


def _micro(sim_dir: Path, repeat: int) -> list[tuple[str, str]]:
    import evt3

    from stages.decode.codecs.evt3 import Evt3Decoder
    from stages.decode.codecs.ouster import OusterScanDecoder

    bag = sim_dir / "bag"
    rows = []
    n_bytes = _bag_bytes(bag)

    def read_raw() -> None:
        with BagReader(bag) as reader:
            for _ in reader.messages(raw=True):
                pass

    t = _best(read_raw, repeat)
    rows.append(("bag read, raw (mini)", f"{n_bytes / t / 1e6:.0f} MB/s"))

    events = _packets(bag, "/event_camera_0/events", "seq")
    mb = sum(len(p) for p in events) / 1e6

    def ours() -> int:
        dec = Evt3Decoder(320, 240)
        return sum(c.t_us.size for c in [*(dec.feed(p) for p in events), dec.flush()])

    def pypi() -> int:
        dec = evt3.Decoder(320, 240)
        return sum(len(c.x) for c in (dec.feed(p) for p in events) if c is not None)

    ours(), pypi()  # warm-up (numba cache load)
    n_ours, n_pypi = ours(), pypi()
    t_ours, t_pypi = _best(ours, repeat), _best(pypi, repeat)
    rows.append((f"EVT3 decode, ours ({len(events)} packets, {mb:.1f} MB)",
                 f"{n_ours / t_ours / 1e6:.1f} Mev/s ({mb / t_ours:.0f} MB/s)"))
    rows.append(("EVT3 decode, evt3 PyPI (same packets)",
                 f"{n_pypi / t_pypi / 1e6:.1f} Mev/s ({mb / t_pypi:.0f} MB/s)"))

    lidar = _packets(bag, "/lidar_packets", "")
    metadata = (sim_dir / "rig" / "ouster_metadata.json").read_text()

    def scans() -> int:
        dec = OusterScanDecoder(metadata)
        return sum(len(dec.add_packet(p, i)) for i, p in enumerate(lidar)) + len(dec.finish())

    n_scans = scans()
    t = _best(scans, repeat)
    rows.append((f"LiDAR decode, OusterScanDecoder ({n_scans} scans 64x1024)", f"{n_scans / t:.0f} scans/s"))
    return rows


def _camera_packets(bag: Path, topic: str) -> tuple[list[tuple[int, bytes]], int, int]:
    """(log time ns, EVT3 bytes) of a topic's EventPackets in seq order, and the sensor width, height."""
    rows, size = [], (0, 0)
    with BagReader(bag) as reader:
        for msg in reader.messages([topic], raw=False):
            rows.append((int(msg.data.seq), msg.log_time_ns, np.asarray(msg.data.events).tobytes()))
            size = (int(msg.data.width), int(msg.data.height))
    return [(t, b) for _, t, b in sorted(rows)], *size


def _cd_packets(bag: Path, topic: str, rate_ev_per_s: float, seed: int) -> Iterator[tuple[int, Any]]:
    """(log time ns, EventPacket) of `topic`'s stream rewritten with CD events at `rate_ev_per_s` beside its own
    triggers, 1 ms packets, in time order; log times follow the original packets' sensor -> record time fit."""
    sys.path.insert(0, str(REPO_ROOT / "bench"))
    from bench_evt3 import synthetic_events

    from schemas.messages import rig_typestore
    from stages.decode.codecs.evt3 import Evt3Decoder
    from stages.simulate.evt3_encoder import encode_evt3, split_packets, word_times_us
    from stages.simulate.messages import MessageFactory

    packets, width, height = _camera_packets(bag, topic)
    dec = Evt3Decoder(width, height)
    chunks = []
    fit_t, fit_log = [], []
    for log_ns, data in packets:
        chunk = dec.feed(data)
        chunks.append(chunk)
        if chunk.trig_t_us.size:
            fit_t.append(int(chunk.trig_t_us[-1]))
            fit_log.append(log_ns)
    chunks.append(dec.flush())
    tt, te, ti = (np.concatenate([getattr(c, f) for c in chunks]) for f in ("trig_t_us", "trig_edge", "trig_id"))
    slope, offset = np.polyfit(np.array(fit_t, dtype=float), np.array(fit_log, dtype=float), 1)
    msgs = MessageFactory(rig_typestore())
    name = topic.strip("/").split("/")[0]
    seq, last_us = 0, None
    for a in range(int(tt[0]), int(tt[-1]), 1_000_000):
        b = min(a + 1_000_000, int(tt[-1]) + 1)
        t, x, y, p = synthetic_events(int(rate_ev_per_s * (b - a) / 1e6), seed + seq, a, width, height,
                                      rate_ev_per_s)[:4]
        keep = t < b
        sel = (tt >= a) & (tt < b)
        words = encode_evt3(t[keep], x[keep], y[keep], p[keep], tt[sel], te[sel], ti[sel], t_from_us=last_us)
        wt = word_times_us(words)
        wt += round((a - int(wt[0])) / 2**24) * 2**24  # word_times_us counts from its first TIME_HIGH's epoch
        last_us = int(wt[-1])
        parts = split_packets(words, wt, 1000)
        ends = np.cumsum([pk.size for pk in parts]) - 1
        for pkt, end in zip(parts, ends.tolist(), strict=True):
            log_ns = int(slope * wt[end] + offset)
            header = msgs.header(log_ns - 200_000, name)
            yield log_ns, msgs.event_packet(header, width, height, seq, pkt)
            seq += 1


def _tagged(topic: str, items: Iterator[tuple[int, Any]]) -> Iterator[tuple[int, str, Any]]:
    for t_ns, msg in items:
        yield t_ns, topic, msg


def _with_cd_events(src: Path, out: Path, rate_ev_per_s: float) -> Path:
    """A copy of simulator output `src` (bag + rig) whose event streams carry CD events (see the module doc)."""
    import heapq
    import shutil

    from pipeline.bags import BagWriter

    out.mkdir(parents=True, exist_ok=True)
    shutil.copytree(src / "rig", out / "rig")
    with BagReader(src / "bag") as reader:
        topics = {t: s.msgtype for t, s in reader.topics.items()}
    event_topics = sorted(t for t, m in topics.items() if m == "event_camera_msgs/msg/EventPacket")
    with BagWriter(out / "bag") as bag, BagReader(src / "bag") as reader:
        for topic, msgtype in sorted(topics.items()):
            bag.add_topic(topic, msgtype)
        copied = ((m.log_time_ns, m.topic, m.data) for m in reader.messages(
            [t for t in topics if t not in event_topics], raw=True))
        streams = [_tagged(topic, _cd_packets(src / "bag", topic, rate_ev_per_s, 7 * i))
                   for i, topic in enumerate(event_topics)]
        for t_ns, topic, payload in heapq.merge(copied, *streams, key=lambda item: item[0]):
            if isinstance(payload, bytes):
                bag.write_raw(topic, t_ns, payload)
            else:
                bag.write(topic, t_ns, payload)
    return out


def _fragmented(payloads: list[bytes], mtu: int = 1500) -> bytes:
    """A nanosecond big-endian Ethernet pcap, each UDP datagram fragmented at `mtu` (as off a NIC)."""
    import struct

    out = [struct.pack(">IHHiIII", 0xA1B23C4D, 2, 4, 0, 0, 65535, 1)]
    step = (mtu - 20) // 8 * 8
    for ident, payload in enumerate(payloads):
        t_ns = 10**18 + ident * 1_562_500
        udp = struct.pack(">HHHH", 7502, 7502 if len(payload) > 48 else 7503, 8 + len(payload), 0) + payload
        for off in range(0, len(udp), step):
            chunk = udp[off:off + step]
            more = off + len(chunk) < len(udp)
            ip = struct.pack(">BBHHHBBH4s4s", 0x45, 0, 20 + len(chunk), ident & 0xFFFF,
                             (0x2000 if more else 0) | off // 8, 64, 17, 0, bytes(4), bytes(4)) + chunk
            eth = b"\xff" * 6 + b"\x02" * 6 + b"\x08\x00" + ip
            out.append(struct.pack(">IIII", t_ns // 10**9, t_ns % 10**9, len(eth), len(eth)) + eth)
    return b"".join(out)


def _pcap_readers(repeat: int, copies: int = 50) -> list[tuple[str, str]]:
    """Our pcap reader vs ouster-sdk's PcapPacketSource on the OS2 fixture repeated `copies` times, whole and
    fragmented at MTU 1500 (the fixture's directory: ../shared/fixtures)."""
    from ouster.sdk.pcap import PcapPacketSource

    from stages.decode.codecs.ouster_pcap import read_pcap_packets

    fixture = Path(__file__).resolve().parents[1].parent / "shared/fixtures/ouster_os2_128_single"
    pcap = fixture / "OS-2-128-U1_v2.3.0_1024x10.pcap"
    if not pcap.is_file():
        return [("pcap readers", f"skipped: {pcap} not found")]
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench_pcap_") as tmp:
        data = pcap.read_bytes()
        whole, frag, meta = Path(tmp) / "whole.pcap", Path(tmp) / "frag.pcap", Path(tmp) / "m.json"
        whole.write_bytes(data[:24] + data[24:] * copies)
        meta.write_text(pcap.with_suffix(".json").read_text())
        payloads = [p for _, _, p in read_pcap_packets(pcap)]
        frag.write_bytes(_fragmented(payloads * copies))
        (Path(tmp) / "frag.json").write_text(meta.read_text())
        (Path(tmp) / "whole.json").write_text(meta.read_text())
        for name, path in (("whole datagrams", whole), ("fragmented, MTU 1500", frag)):
            mb = path.stat().st_size / 1e6
            n_ours = sum(1 for _ in read_pcap_packets(path, 7502, 7503))
            n_sdk = sum(1 for _ in PcapPacketSource(str(path), meta=[str(path.with_suffix(".json"))]))
            t_ours = _best(lambda p=path: sum(1 for _ in read_pcap_packets(p, 7502, 7503)), repeat)
            t_sdk = _best(lambda p=path: sum(1 for _ in PcapPacketSource(str(p), meta=[str(p.with_suffix(".json"))])),
                          repeat)
            rows.append((f"pcap read, ours ({name}, {mb:.0f} MB, {n_ours} datagrams)", f"{mb / t_ours:.0f} MB/s"))
            rows.append((f"pcap read, ouster-sdk PcapPacketSource ({n_sdk} datagrams)", f"{mb / t_sdk:.0f} MB/s"))
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--mini", type=Path, default=None, help="existing simulator output of the mini preset")
    parser.add_argument("--full60", type=Path, default=None,
                        help="existing `--preset full --duration 60 --no-camera-pixels` simulator output")
    parser.add_argument("--cd-rate", type=float, default=1e6, help="CD events per second per event camera (full60)")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--pcap-only", action="store_true", help="only our pcap reader vs ouster-sdk's")
    parser.add_argument("--worker", nargs=3, metavar=("BAG", "RIG", "OUT"), help=argparse.SUPPRESS)
    parser.add_argument("--pss", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--raw-worker", metavar="BAG", help=argparse.SUPPRESS)
    parser.add_argument("--ours", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        _worker_decode(*args.worker, sample_pss=args.pss)
        return
    if args.raw_worker:
        _worker_raw_read(args.raw_worker, args.ours)
        return
    rows: list[tuple[str, str]] = _pcap_readers(args.repeat)
    if args.pcap_only:
        _print(rows)
        return
    with tempfile.TemporaryDirectory(prefix="bench_decode_") as tmp:
        tmp_dir = Path(tmp)
        mini = args.mini or _simulate("mini", 8.0, tmp_dir / "mini")
        for duration in (30.0, 60.0):
            sim = _simulate("sync", duration, tmp_dir / f"sync{int(duration)}")
            r = _timed_and_peak(sim, tmp_dir / f"out_sync{int(duration)}")
            mb = _bag_bytes(sim / "bag") / 1e6
            rows.append((f"decode, sync {duration:.0f} s bag ({mb:.1f} MB)",
                         f"{r['wall_s']:.2f} s, {mb / r['wall_s']:.1f} MB/s, peak PSS {r['pss_mb']:.0f} MB"))
        rows += _decode_beside_raw("mini bag", mini, tmp_dir / "out_mini", pairs=5)
        if args.full60 is not None:
            t0 = time.perf_counter()
            full = _with_cd_events(args.full60, tmp_dir / "full60_cd", args.cd_rate)
            rows.append((f"full60 bag with CD events at {args.cd_rate / 1e6:g} Mev/s per camera: written",
                         f"{time.perf_counter() - t0:.0f} s"))
            rows += _decode_beside_raw("full60 bag", full, tmp_dir / "out_full60", duration_s=60.0, pairs=2)
        rows += _micro(mini, args.repeat)
    _print(rows)


def _print(rows: list[tuple[str, str]]) -> None:
    width = max(len(k) for k, _ in rows)
    print(f"{'measure':<{width}}  result")
    for key, value in rows:
        print(f"{key:<{width}}  {value}")


if __name__ == "__main__":
    main()
