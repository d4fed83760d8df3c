"""Encoder latency at paper size: early fusion vs late fusion vs late fusion + streaming cache (the paper's appendix
"Analysis of the computational cost of the late-fusion MAE", tables `tab:hmae_latency` (RTX 5090) and
`tab:hmae_latency_jetson` (Orin NX); protocol of MODEL_NOTES section 3.4).

Models: the encoders only (front-ends + transformer stacks + final norm, no decoder), built on this host with random
weights: late fusion W = 576, 9 heads, depths 3 + 2 + 4 (`cross_depth=4`, the latency table's parameter match),
early fusion W = 768, D = 12; both print their transformer-block parameters (the paper's 83.7 M / 85.0 M) and
their whole encoder's. B = 1, T = 8, every tube visible (5264 tokens), fp32, eval() + torch.inference_mode().
* late, early: the full forward over one window (what a model without a cache runs every 0.2 s step);
* late + cache: one steady-state `models.streaming.StreamingCore` step (spatial encoders on the newest frames, the
  IMU front-end on the window's IMU input, temporal + cross-modal stages over the window; the cache of the previous
  7 steps is passed in, as in the ONNX graph).
FLOPs: one forward / step counted on the meta device (`models.mae_cost`, `models.streaming`).

CPU timing (always): `--warmup` untimed rounds, then `--rounds` interleaved rounds, each running every model once in
the order late, early, late + cache, reversed every other round (ABC CBA ...), so a slow spell of a shared host costs
all models alike; per model the median and the IQR (25th-75th percentile) of the rounds, and per-round ratios
(median and min-max over rounds). Threads: `--threads` (torch.set_num_threads, and OMP_NUM_THREADS /
MKL_NUM_THREADS set before torch is imported). Eager mode (torch.compile on CPU did not pay off here, MODEL_NOTES
section 3.4). CUDA (when available and `--device` is auto or cuda): every model under
torch.compile(mode="reduce-overhead") (CUDA graphs), `--cuda-warmup` (25) warm-up then `--cuda-iters` (20) timed
calls, each timed with CUDA events and synchronized, as in the paper; `--cuda-dtype bfloat16` runs under autocast.

CPU numbers are CPU numbers: a B = 1 GPU is launch-bound, a CPU closer to FLOP-bound, so the CPU ratios are not the
paper's GPU ratios (they follow the FLOP ratios more closely).

Usage: .venv/bin/python bench/bench_latency.py [--threads 2] [--rounds 4] [--warmup 1] [--device auto]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path


def _args() -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--threads", type=int, default=2, help="CPU threads (torch and OpenMP); default 2")
    p.add_argument("--rounds", type=int, default=4,
                   help="timed interleaved CPU rounds; default 4 (a round ~55 s on 2 shared cores)")
    p.add_argument("--warmup", type=int, default=1, help="untimed CPU rounds first; default 1")
    p.add_argument("--device", choices=("auto", "cpu", "cuda"), default="auto",
                   help="auto: the CPU table, and the CUDA table too when CUDA is available")
    p.add_argument("--cuda-warmup", type=int, default=25)
    p.add_argument("--cuda-iters", type=int, default=20)
    p.add_argument("--cuda-dtype", choices=("float32", "bfloat16"), default="float32")
    p.add_argument("--no-compile", action="store_true", help="CUDA: eager instead of torch.compile")
    return p.parse_args()


ARGS = _args() if __name__ == "__main__" else None
if ARGS is not None:  # before torch is imported
    os.environ["OMP_NUM_THREADS"] = os.environ["MKL_NUM_THREADS"] = str(ARGS.threads)

import torch  # noqa: E402
from torch import Tensor, nn  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from models.fusion_encoder import FusionEncoder  # noqa: E402
from models.mae_cost import encoder_flops  # noqa: E402
from models.mae_presets import mae_preset  # noqa: E402
from models.masking import Masks, full_masks  # noqa: E402
from models.presets import Modality  # noqa: E402
from models.streaming import StreamingCore, StreamingEncoder, stage_flops, step_inputs, streaming_step_flops  # noqa: E402

MODELS = ("late", "early", "late + cache")
# the paper's milliseconds: RTX 5090 compiled (tab:hmae_latency), Orin NX compiled and eager (tab:hmae_latency_jetson)
PAPER_5090 = {"early": 11.35, "late": 7.61, "late + cache": 6.68}
PAPER_ORIN = {"early": 288.0, "late": 136.0, "late + cache": 112.0}
PAPER_ORIN_EAGER = {"late": 235.0, "late + cache": 214.0}
PAPER_PARAMS = {"early": 85.0, "late": 83.7, "late + cache": 83.7}
RATIOS = (("early / late", "early", "late"), ("late / (late + cache)", "late", "late + cache"),
          ("early / (late + cache)", "early", "late + cache"))


def build_encoders() -> dict[str, FusionEncoder]:
    torch.manual_seed(0)
    out = {}
    for name, arch, cross in (("late", "late_fusion", 4), ("early", "early_fusion", None)):
        config = mae_preset(arch, "paper", cross_depth=cross)  # type: ignore[arg-type]
        out[name] = FusionEncoder(config.modalities, config.encoder).eval()
    return out


def params(encoder: FusionEncoder) -> tuple[int, int]:
    """(transformer blocks: spatial + temporal + cross, the whole encoder)."""
    def count(m: nn.Module) -> int:
        return sum(p.numel() for p in m.parameters())

    return count(encoder.spatial) + count(encoder.temporal) + count(encoder.cross), count(encoder)


def window_inputs(encoder: FusionEncoder, device: torch.device) -> tuple[dict[Modality, Tensor], Masks]:
    g = torch.Generator().manual_seed(1)
    inputs = {s.name: torch.randn((1, *s.input_shape), generator=g).to(device) for s in encoder.specs}
    return inputs, full_masks(encoder.specs, 1, device)


def runners(encoders: dict[str, FusionEncoder], device: torch.device) -> dict[str, Callable[[], object]]:
    """Zero-argument callables, one per model, on fixed inputs (the cache warmed by 7 streamed steps)."""
    late, early = encoders["late"], encoders["early"]
    inputs, masks = window_inputs(late, device)
    stream = StreamingEncoder(late)
    g = torch.Generator().manual_seed(2)
    with torch.inference_mode():
        for _ in range(7):
            stream.step(*step_inputs(late.specs, 1, device, g))
    cache = stream.cache()
    assert cache is not None
    frames, imu = step_inputs(late.specs, 1, device, g)
    core = StreamingCore(late)
    return {
        "late": lambda: late(inputs, masks).tokens,
        "early": lambda: early(inputs, masks).tokens,
        "late + cache": lambda: core(frames, imu, cache)[0].tokens,
    }


def quartiles(xs: list[float]) -> tuple[float, float, float]:
    if len(xs) == 1:
        return xs[0], xs[0], xs[0]
    q1, q2, q3 = statistics.quantiles(xs, n=4, method="inclusive")
    return q1, q2, q3


def time_cpu(run: dict[str, Callable[[], object]], rounds: int, warmup: int) -> dict[str, list[float]]:
    """Seconds per call, per model, over interleaved rounds (ABC, CBA, ...)."""
    times: dict[str, list[float]] = {m: [] for m in MODELS}
    with torch.inference_mode():
        for r in range(warmup + rounds):
            order = MODELS if r % 2 == 0 else MODELS[::-1]
            for m in order:
                t0 = time.perf_counter()
                run[m]()
                dt = time.perf_counter() - t0
                if r >= warmup:
                    times[m].append(dt)
            if r >= warmup:
                print(f"  round {r - warmup + 1}/{rounds}: " + ", ".join(f"{m} {times[m][-1]:.2f} s" for m in MODELS),
                      file=sys.stderr, flush=True)
    return times


def time_cuda(run: dict[str, Callable[[], object]], warmup: int, iters: int, compile_: bool,
              dtype: torch.dtype) -> dict[str, list[float]]:
    """Seconds per call, per model: CUDA events around each call, synchronized, after `warmup` calls."""
    times: dict[str, list[float]] = {}
    for m in MODELS:
        fn = torch.compile(run[m], mode="reduce-overhead") if compile_ else run[m]
        with torch.inference_mode(), torch.autocast("cuda", dtype=dtype, enabled=dtype != torch.float32):
            for _ in range(warmup):
                torch.compiler.cudagraph_mark_step_begin()
                fn()
            torch.cuda.synchronize()
            out = []
            for _ in range(iters):
                start, end = torch.cuda.Event(enable_timing=True), torch.cuda.Event(enable_timing=True)
                torch.compiler.cudagraph_mark_step_begin()
                start.record()
                fn()
                end.record()
                torch.cuda.synchronize()
                out.append(start.elapsed_time(end) / 1e3)
        times[m] = out
    return times


def latency_table(times: dict[str, list[float]], unit: float, flops: dict[str, int], counts: dict[str, tuple[int, int]],
                  label: str) -> str:
    ms = {m: quartiles([t * unit for t in times[m]]) for m in MODELS}
    rows = [f"| model | blocks (M) | encoder (M) | GFLOPs (meta) | {label} median ms | IQR ms | speedup vs early "
            "| paper 5090 ms | paper 5090 speedup | paper Orin NX compile ms |",
            "|---|---|---|---|---|---|---|---|---|---|"]
    for m in ("early", "late", "late + cache"):
        q1, q2, q3 = ms[m]
        blocks, total = counts[m]
        rows.append(f"| {m} | {blocks / 1e6:.1f} (paper {PAPER_PARAMS[m]}) | {total / 1e6:.1f} | {flops[m] / 1e9:.1f} "
                    f"| {q2:.1f} | {q1:.1f}-{q3:.1f} | {ms['early'][1] / q2:.2f}x | {PAPER_5090[m]} "
                    f"| {PAPER_5090['early'] / PAPER_5090[m]:.2f}x | {PAPER_ORIN[m]:.0f} |")
    return "\n".join(rows)


def ratio_table(times: dict[str, list[float]], flops: dict[str, int], label: str) -> str:
    rows = [f"| ratio | {label} per-round median | {label} min-max | FLOPs | paper 5090 | paper Orin NX compile "
            "| paper Orin NX eager |", "|---|---|---|---|---|---|---|"]
    for name, a, b in RATIOS:
        per_round = [x / y for x, y in zip(times[a], times[b])]
        eager = (f"{PAPER_ORIN_EAGER[a] / PAPER_ORIN_EAGER[b]:.2f}x" if a in PAPER_ORIN_EAGER and b in PAPER_ORIN_EAGER
                 else "-")
        rows.append(f"| {name} | {statistics.median(per_round):.2f}x | {min(per_round):.2f}-{max(per_round):.2f}x "
                    f"| {flops[a] / flops[b]:.2f}x | {PAPER_5090[a] / PAPER_5090[b]:.2f}x "
                    f"| {PAPER_ORIN[a] / PAPER_ORIN[b]:.2f}x | {eager} |")
    return "\n".join(rows)


def main(args: argparse.Namespace) -> None:
    torch.set_num_threads(args.threads)
    t0 = time.perf_counter()
    encoders = build_encoders()
    counts = {"late": params(encoders["late"]), "early": params(encoders["early"])}
    counts["late + cache"] = counts["late"]
    late_stages = stage_flops(encoders["late"])
    flops = {"late": late_stages["total"], "early": encoder_flops(encoders["early"]),
             "late + cache": streaming_step_flops(encoders["late"])}
    share = late_stages["cacheable"] / late_stages["total"]
    cpu_name = next((line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                     if line.startswith("model name")), platform.processor()) if Path("/proc/cpuinfo").exists() \
        else platform.processor()
    print(f"# Encoder latency, B=1, T=8, 5264 tokens, fp32 (built in {time.perf_counter() - t0:.1f} s)\n")
    print(f"torch {torch.__version__}, CPU {cpu_name} ({os.cpu_count()} logical cores), threads {args.threads} "
          f"(torch.get_num_threads() = {torch.get_num_threads()}, "
          f"OMP_NUM_THREADS = {os.environ.get('OMP_NUM_THREADS')}), load average {os.getloadavg()[0]:.1f} at start\n")
    print(f"Late fusion FLOPs by stage (meta device): front-ends {late_stages['front_ends'] / 1e9:.1f} G, spatial "
          f"{late_stages['spatial'] / 1e9:.1f} G, temporal {late_stages['temporal'] / 1e9:.1f} G, cross "
          f"{late_stages['cross'] / 1e9:.1f} G; cached share (frame front-ends + spatial) {share:.4f}, so a step costs "
          f"1 - 7/8 x {share:.4f} = {1 - 7 / 8 * share:.4f} of a forward (counted: "
          f"{flops['late + cache'] / flops['late']:.4f}).\n")

    device = torch.device("cpu")
    run = runners(encoders, device)
    print(f"CPU: eager, {args.warmup} warm-up round(s), {args.rounds} interleaved rounds (ABC CBA ...)",
          file=sys.stderr)
    t1 = time.perf_counter()
    times = time_cpu(run, args.rounds, args.warmup)
    print(f"## CPU ({args.threads} threads, eager, {args.rounds} interleaved rounds after {args.warmup} warm-up, "
          f"{time.perf_counter() - t1:.0f} s)\n")
    print(latency_table(times, 1e3, flops, counts, "CPU"))
    print()
    print(ratio_table(times, flops, "CPU"))
    print()

    if args.device in ("auto", "cuda") and torch.cuda.is_available():
        device = torch.device("cuda")
        for enc in encoders.values():
            enc.to(device)
        dtype = torch.bfloat16 if args.cuda_dtype == "bfloat16" else torch.float32
        times = time_cuda(runners(encoders, device), args.cuda_warmup, args.cuda_iters, not args.no_compile, dtype)
        mode = "eager" if args.no_compile else 'torch.compile(mode="reduce-overhead")'
        label = torch.cuda.get_device_name()
        print(f"## CUDA ({label}, {mode}, {args.cuda_dtype}, {args.cuda_iters} iterations after {args.cuda_warmup} "
              "warm-up, CUDA events)\n")
        print(latency_table(times, 1e3, flops, counts, "CUDA"))
        print()
        print(ratio_table(times, flops, "CUDA"))
    elif args.device == "cuda":
        print("CUDA requested but not available: CPU table only.")


if __name__ == "__main__":
    assert ARGS is not None
    main(ARGS)
