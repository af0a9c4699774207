"""Design the `edge` preset by measurement (issue 13, item 1): candidate configs, random weights.

Each candidate is exported through evaedge's own export pipeline (trace, simplify, MAC count,
parity) at 288×352 (a DAVIS346 padded to /32), then all candidates' onnxruntime step loops run
interleaved (states evolve, windows reset) with the same threads, beside the float32 matmul
rate of the same process (numpy, same threads). The goal: p99 step <= the time of 0.55 G matmul
MACs. The machine is shared: read figures as ratios within one run.

--clock cpu (with --threads 1) times each step in CPU time of the calling thread, where onnxruntime
runs every kernel with one thread: the work itself, nearly independent of other load; the matmul
rate is then measured the same way (one thread, CPU time). Its ratio is the robust ranking on a
busy machine; --clock wall --threads 2 is what a user sees.

    nice -n 5 python benchmarks/edge_design.py --threads 2 --steps 300 --json edge_design.json
    python benchmarks/edge_design.py --only small,edge   # a subset
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import tempfile
import time
import sys
from pathlib import Path


from machine import cpu_line, pin_blas_threads  # noqa: E402  (benchmarks/machine.py)

pin_blas_threads()

import numpy as np  # noqa: E402

BUDGET_GMACS = 0.55  # the goal: p99 step <= this many G matmul-MACs of time

# name -> (base preset, changes). The notes say what each one tests.
CANDIDATES: dict[str, tuple[str, dict, str]] = {
    "small": ("small", {}, "baseline: the shipped preset"),
    "s-no4": ("small", dict(levels=(32, 16, 8), hidden=(48, 40, 40), head=(32, 32, 32)),
              "small without its 1/4 level"),
    "s-no4-sep": ("small", dict(levels=(32, 16, 8), hidden=(48, 40, 40), head=(32, 32, 32),
                                separable=True), "... + separable GRU/head convs"),
    "n16-8": ("small", dict(levels=(16, 8), hidden=(32, 32), head=(32, 32), mask_channels=32,
                            enc_channels=(16, 24, 32, 32, 48)), "two levels (1/16, 1/8), 32 wide"),
    "n16-8-sep": ("small", dict(levels=(16, 8), hidden=(32, 32), head=(32, 32), mask_channels=32,
                                enc_channels=(16, 24, 32, 32, 48), separable=True),
                  "... + separable"),
    "n3-24": ("small", dict(levels=(32, 16, 8), hidden=(32, 32, 24), head=(32, 32, 24), mask_channels=24,
                            enc_channels=(16, 16, 24, 32, 32)), "three levels, narrow"),
    "n3-24-sep": ("small", dict(levels=(32, 16, 8), hidden=(32, 32, 32), head=(32, 32, 32),
                                mask_channels=32, enc_channels=(16, 16, 32, 32, 32), separable=True),
                  "three levels, 32 wide, separable"),
    "n3-sep-r0": ("small", dict(levels=(32, 16, 8), hidden=(32, 32, 32), head=(32, 32, 32),
                                mask_channels=32, enc_channels=(16, 16, 32, 32, 32), separable=True,
                                corr_radius=0), "... without the local correlation"),
    "n3-sep-bil": ("small", dict(levels=(32, 16, 8), hidden=(32, 32, 32), head=(32, 32, 32),
                                 mask_channels=32, enc_channels=(16, 16, 32, 32, 32), separable=True,
                                 upsample="bilinear"), "... bilinear instead of convex upsampling"),
    "small-sep": ("small", dict(separable=True), "small, separable GRU/head convs (keeps 1/4)"),
    "sep4-narrow": ("small", dict(separable=True, enc_channels=(16, 16, 24, 32, 32), hidden=(32, 32, 32, 16),
                                  head=(32, 32, 32, 16), mask_channels=16), "four levels, narrow, separable"),
    "sep-16-8-4": ("small", dict(separable=True, levels=(16, 8, 4), hidden=(32, 32, 24), head=(32, 32, 24),
                                 mask_channels=24), "levels 1/16-1/4, separable"),
    "edge-pad": ("small", dict(separable=True, levels=(32, 16, 8), hidden=(32, 32, 32), head=(32, 32, 32),
                               enc_channels=(16, 16, 24, 32, 32), upsample="bilinear"),
                 "three levels, separable with GRU inputs padded to x16, bilinear"),
    "edge-pad-cvx": ("small", dict(separable=True, levels=(32, 16, 8), hidden=(32, 32, 32), head=(32, 32, 32),
                                   enc_channels=(16, 16, 24, 32, 32), mask_channels=32),
                     "... convex upsampling"),
    "edge-shuf": ("small", dict(separable=True, levels=(32, 16, 8), hidden=(32, 32, 32), head=(32, 32, 32),
                                enc_channels=(16, 16, 24, 32, 32), upsample="bilinear", resample="shuffle"),
                  "edge-pad with bilinear as conv + DepthToSpace (no Resize)"),
    "edge-shuf-r0": ("small", dict(separable=True, levels=(32, 16, 8), hidden=(32, 32, 32), head=(32, 32, 32),
                                   enc_channels=(16, 16, 24, 32, 32), upsample="bilinear", resample="shuffle",
                                   corr_radius=0), "... without the local correlation"),
    "edge-shuf-nores": ("small", dict(separable=True, levels=(32, 16, 8), hidden=(32, 32, 32), head=(32, 32, 32),
                                      enc_channels=(16, 16, 24, 32, 32), enc_blocks=(0, 0, 0, 0, 0),
                                      upsample="bilinear", resample="shuffle"),
                        "edge-shuf without the encoder's 1/8 residual block"),
}


def parse_args():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--threads", type=int, default=2, help="onnxruntime intra-op threads (and numpy's)")
    ap.add_argument("--steps", type=int, default=300, help="timed steps per candidate")
    ap.add_argument("--warmup", type=int, default=15)
    ap.add_argument("--size", default="288x352", help="graph input size HxW")
    ap.add_argument("--only", default="", help="comma list of candidate names (default: all)")
    ap.add_argument("--extra", default="", help="JSON {name: [base, {changes}]} to add candidates")
    ap.add_argument("--clock", choices=("wall", "cpu"), default="wall",
                    help="wall: elapsed; cpu: thread CPU time (use with --threads 1)")
    ap.add_argument("--json", default=None, help="write the table here")
    return ap.parse_args()


def build(base: str, changes: dict):
    import torch

    from evaedge.models import EvaFlow, get_preset

    torch.manual_seed(0)
    return EvaFlow(get_preset(base).replace(name="edge-candidate", **changes)).eval()


def export(name: str, model, workdir: Path, height: int, width: int):
    from evaedge.export import export_model

    return export_model(model, workdir / f"{name}.onnx", height=height, width=width)


def matmul_rate(clock: str, seconds: float = 0.6) -> float:
    """Best float32 matmul rate (GMAC/s) in this process, timed on `clock`."""
    from evaedge.runtime.profile import matmul_gmacs

    return matmul_gmacs(seconds, sizes=512, clock=time.perf_counter if clock == "wall" else time.thread_time)


def time_all(paths: dict, threads: int, height: int, width: int, warmup: int, steps: int, clock: str):
    """Interleaved per-step wall times (ms) of every candidate, matmul rate before/between/after."""
    from evaedge.export.parity import iter_steps, random_bins, window_resets
    from evaedge.runtime import Runtime

    now = time.perf_counter if clock == "wall" else time.thread_time
    sessions = {n: Runtime(p, threads) for n, p in paths.items()}
    bins = random_bins(warmup + steps, height, width, seed=1)
    loops = {n: iter_steps(s, bins, window_resets(len(bins), s.contract.bins_per_window))
             for n, s in sessions.items()}
    times = {n: [] for n in sessions}
    rates = [matmul_rate(clock)]
    for i in range(len(bins)):
        for name, loop in loops.items():
            t0 = now()
            next(loop)
            if i >= warmup:
                times[name].append((now() - t0) * 1e3)
        if i == len(bins) // 2:
            rates.append(matmul_rate(clock))
    rates.append(matmul_rate(clock))
    return {n: np.asarray(t) for n, t in times.items()}, rates


def main():
    args = parse_args()
    import torch

    torch.set_num_threads(args.threads)
    height, width = (int(v) for v in args.size.lower().split("x"))
    candidates = dict(CANDIDATES)
    for name, (base, changes) in (json.loads(args.extra) if args.extra else {}).items():
        candidates[name] = (base, {k: tuple(v) if isinstance(v, list) else v for k, v in changes.items()},
                            "extra")
    if args.only:  # the named ones, and every --extra
        keep = set(args.only.split(",")) | set(json.loads(args.extra) if args.extra else ())
        candidates = {n: c for n, c in candidates.items() if n in keep}
    from evaedge.models import count_params

    rows, paths, start = {}, {}, time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="edge-design-") as work:
        for name, (base, changes, note) in candidates.items():
            model = build(base, changes)
            report = export(name, model, Path(work), height, width)
            paths[name] = report.path
            rows[name] = dict(note=note, base=base, changes={k: list(v) if isinstance(v, tuple) else v
                                                             for k, v in changes.items()},
                              params=count_params(model), macs=report.macs.conv_macs,
                              nodes=report.nodes_after, parity_px=report.max_parity_px)
            print(f"exported {name} ({time.perf_counter() - start:.0f} s): "
                  f"{report.macs.conv_macs / 1e6:.0f} MMAC, {report.nodes_after} nodes", flush=True)
        times, rates = time_all(paths, args.threads, height, width, args.warmup, args.steps, args.clock)
    rate = max(rates)
    budget_ms = BUDGET_GMACS / rate * 1e3
    for name, t in times.items():
        p50, p99 = np.percentile(t, [50, 99])
        rows[name].update(p50_ms=float(p50), p99_ms=float(p99), p99_gmac_equiv=float(p99 * rate / 1e3),
                          meets=bool(p99 <= budget_ms))
    print(f"\nCPU: {cpu_line()} (shared machine)")
    print(f"{args.size}, {args.threads} threads, {args.clock} clock, {args.steps} steps each, interleaved; matmul "
          f"{', '.join(f'{r:.0f}' for r in rates)} GMAC/s (best {rate:.0f}) -> budget "
          f"{BUDGET_GMACS} G matmul-MACs = {budget_ms:.2f} ms")
    print(f"{'candidate':<12}{'params':>9}{'MMAC':>7}{'nodes':>6}{'p50 ms':>8}{'p99 ms':>8}"
          f"{'p99 GMAC-eq':>12}  goal  note")
    for name, r in rows.items():
        print(f"{name:<12}{r['params'] / 1e3:>8.0f}k{r['macs'] / 1e6:>7.0f}{r['nodes']:>6}{r['p50_ms']:>8.2f}"
              f"{r['p99_ms']:>8.2f}{r['p99_gmac_equiv']:>12.2f}  {'ok' if r['meets'] else '--':<4}  {r['note']}")
    if args.json:
        Path(args.json).write_text(json.dumps(dict(cpu=cpu_line(), size=args.size, threads=args.threads,
                                                   clock=args.clock,
                                                   steps=args.steps, matmul_gmacs=rates,
                                                   budget_ms=budget_ms, rows=rows), indent=1))


if __name__ == "__main__":
    main()
