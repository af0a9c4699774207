"""onnxruntime intra-op threads and spin modes against step time: which session policy suits a
model and size here.

    python benchmarks/bench_threads.py --model edge --sizes 288x352 352x448 480x640
    python benchmarks/bench_threads.py --model edge --sizes 288x352 --threads 1 2 --spin off step --pace-ms 5

One Runtime per (thread count, spin mode), stepped in turn on the same sparse bins (states fed back,
a reset every 11 bins), the order alternating each step so that all see the same minutes of a
shared machine; wall clock (threads are about wall time). `--pace-ms` starts a round of steps every
PACE ms per variant, as a camera delivers bins (the worker threads then sleep between steps, as in
live mode). Prints p50/p99 per variant and size, the p99 in G matmul-MACs (p99 × the float32 matmul
rate of numpy with two BLAS threads, both cores, measured in the same process before each size:
the `edge` budget is 0.55 G at 288x352), the process's CPU cores busy during the steps and the CPU
line. Needs only the runtime (onnxruntime, numpy).
"""

from __future__ import annotations

import argparse
import time

from machine import cpu_line, pin_blas_threads  # benchmarks/machine.py

pin_blas_threads(default=2)  # the matmul rate of both cores, whatever --threads says

import numpy as np  # noqa: E402
from evaedge.runtime import Runtime, resolve_model_path  # noqa: E402
from evaedge.runtime.profile import matmul_gmacs  # noqa: E402
from evaedge.runtime.session import SPIN_MODES  # noqa: E402


def sparse_bins(height: int, width: int, count: int = 8, seed: int = 0) -> list[np.ndarray]:
    """Bins with ~10% of the pixels non-zero, as a UVG bin of a moving scene."""
    rng = np.random.default_rng(seed)
    return [(rng.standard_normal((height, width)) * (rng.random((height, width)) < 0.1)).astype(np.float32)
            for _ in range(count)]


def step_times_ms(model: str, height: int, width: int, variants: list[tuple[int, str]], steps: int,
                  pace_s: float = 0.0) -> dict:
    """{(threads, spin): ([step ms, ...], cores busy)} for runtimes stepped in turn, the order
    alternating each step; with `pace_s` one step of each variant every pace_s."""
    bins = sparse_bins(height, width)
    runtimes = {v: Runtime(model, threads=v[0], spin=v[1]) for v in variants}
    states = {v: rt.initial_state(height, width) for v, rt in runtimes.items()}
    times = {v: [] for v in variants}
    cpu = {v: 0.0 for v in variants}
    wall = {v: 0.0 for v in variants}
    for i in range(steps + 5):  # the first 5: warm-up, untimed
        order = variants if i % 2 else variants[::-1]
        for v in order:
            if pace_s:
                time.sleep(pace_s)  # the idle gap a camera leaves between bins
            start, cpu0 = time.perf_counter(), time.process_time()
            _, states[v] = runtimes[v].step(bins[i % len(bins)], states[v], reset=i % 11 == 0)
            if i >= 5:
                times[v].append((time.perf_counter() - start) * 1e3)
                cpu[v] += time.process_time() - cpu0
                wall[v] += (time.perf_counter() - start)
    return {v: (times[v], cpu[v] / max(wall[v], 1e-9)) for v in variants}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--model", default="edge", help="embedded model name or .onnx path")
    ap.add_argument("--sizes", nargs="+", default=["288x352", "352x448", "480x640"], help="HxW")
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--spin", nargs="+", choices=SPIN_MODES, default=["off"],
                    help="spin modes (Runtime(spin=...)); each thread count runs in each")
    ap.add_argument("--steps", type=int, default=150, help="timed steps per variant")
    ap.add_argument("--pace-ms", type=float, default=0.0, help="sleep this long before each step")
    args = ap.parse_args()
    model = resolve_model_path(args.model)
    variants = [(t, s) for t in args.threads for s in args.spin]
    print(f"{args.model}: {args.steps} steps per variant, interleaved, wall clock"
          f"{f', {args.pace_ms:g} ms sleep before each step' if args.pace_ms else ''}; {cpu_line()}")
    print(f"{'input':>9} {'threads':>7} {'spin':>6} {'p50 ms':>8} {'p99 ms':>8} {'p99 G':>7} {'busy':>5}")
    for size in args.sizes:
        h, w = map(int, size.lower().split("x"))
        rate = matmul_gmacs(0.4)
        for (t, spin), (ms, busy) in step_times_ms(model, h, w, variants, args.steps, args.pace_ms / 1e3).items():
            p99 = np.percentile(ms, 99)
            print(f"{size:>9} {t:>7} {spin:>6} {np.median(ms):>8.2f} {p99:>8.2f} {p99 / 1e3 * rate:>7.2f} "
                  f"{busy:>5.2f}")
        print(f"{size}: matmul {rate:.1f} GMAC/s (two BLAS threads); {cpu_line()}")


if __name__ == "__main__":
    main()
