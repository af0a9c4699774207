"""onnxruntime intra-op threads against step time: which thread count suits a model and size here.

    python benchmarks/bench_threads.py --model edge --sizes 288x352 352x448 480x640
    python benchmarks/bench_threads.py --model default --sizes 288x352 --steps 60

One Runtime per thread count, stepped in turn on the same sparse bins (states fed back, a reset
every 11 bins), the order alternating each step so that both see the same minutes of a shared
machine; wall clock (threads are about wall time). Prints p50/p99 per thread count and size, and
the CPU line. `Runtime(threads=None)` uses the physical cores; on the two CPUs measured (an
AVX-512 Xeon and an AVX2 AMD EPYC, docs/edge.md) no size rule picked the faster count on both.
Needs only the runtime (onnxruntime, numpy).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from machine import cpu_line  # benchmarks/machine.py
from evaedge.runtime import Runtime, resolve_model_path


def sparse_bins(height: int, width: int, count: int = 8, seed: int = 0) -> list[np.ndarray]:
    """Bins with ~10% of the pixels non-zero, as a UVG bin of a moving scene."""
    rng = np.random.default_rng(seed)
    return [(rng.standard_normal((height, width)) * (rng.random((height, width)) < 0.1)).astype(np.float32)
            for _ in range(count)]


def step_times_ms(model: str, height: int, width: int, threads: list[int], steps: int) -> dict:
    """{threads: [step ms, ...]} for runtimes stepped in turn, the order alternating each step."""
    bins = sparse_bins(height, width)
    runtimes = {t: Runtime(model, threads=t) for t in threads}
    states = {t: rt.initial_state(height, width) for t, rt in runtimes.items()}
    times = {t: [] for t in threads}
    for i in range(steps + 5):  # the first 5: warm-up, untimed
        order = threads if i % 2 else threads[::-1]
        for t in order:
            start = time.perf_counter()
            _, states[t] = runtimes[t].step(bins[i % len(bins)], states[t], reset=i % 11 == 0)
            if i >= 5:
                times[t].append((time.perf_counter() - start) * 1e3)
    return times


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--model", default="edge", help="embedded model name or .onnx path")
    ap.add_argument("--sizes", nargs="+", default=["288x352", "352x448", "480x640"], help="HxW")
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--steps", type=int, default=150, help="timed steps per thread count")
    args = ap.parse_args()
    model = resolve_model_path(args.model)
    print(f"{args.model}: {args.steps} steps per thread count, interleaved, wall clock; {cpu_line()}")
    print(f"{'input':>9} {'threads':>7} {'p50 ms':>8} {'p99 ms':>8}")
    for size in args.sizes:
        h, w = map(int, size.lower().split("x"))
        for t, ms in step_times_ms(model, h, w, args.threads, args.steps).items():
            print(f"{size:>9} {t:>7} {np.median(ms):>8.2f} {np.percentile(ms, 99):>8.2f}")


if __name__ == "__main__":
    main()
