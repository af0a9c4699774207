"""Throughput of the streaming UVG builder (UVGStream) at 640×480 with τ = 5 ms bins.

    nice -n 10 python benchmarks/bench_uvg.py                       # defaults below
    python benchmarks/bench_uvg.py --rates 5 20 50 --seconds 0.5 --chunk-us 1000

Events are uniform over the sensor (the cache-unfriendly case) at the given sensor rates, pushed in
chunks of --chunk-us; the clock covers push() and flush() only (event generation excluded). One
core: numpy's kernels used here (np.add.at, elementwise) are single-threaded. Throughput is given
from process CPU time (robust on a shared machine) and wall time; best of --repeat.
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from evaedge.uvg import UVGStream  # noqa: E402


def make_events(rate_mev: float, seconds: float, width: int, height: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    n = int(rate_mev * 1e6 * seconds)
    t = np.sort(rng.integers(0, int(seconds * 1e6), n)).astype(np.int64)
    return (rng.integers(0, width, n).astype(np.uint16), rng.integers(0, height, n).astype(np.uint16),
            t, rng.integers(0, 2, n).astype(np.uint8))


def run(events, chunk_us: int, tau_us: int, width: int, height: int, normalize: str):
    x, y, t, p = events
    edges = np.searchsorted(t, np.arange(0, int(t[-1]) + chunk_us + 1, chunk_us))
    stream = UVGStream(t0_us=0, tau_us=tau_us, height=height, width=width, normalize=normalize)
    bins = 0
    start, cpu = time.perf_counter(), time.process_time()
    for lo, hi in zip(edges[:-1], edges[1:]):
        bins += len(stream.push(x[lo:hi], y[lo:hi], t[lo:hi], p[lo:hi]))
    bins += len(stream.flush())
    return time.process_time() - cpu, time.perf_counter() - start, bins


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rates", type=float, nargs="+", default=[2, 10, 20, 50],
                    help="sensor event rates, M events/s")
    ap.add_argument("--seconds", type=float, default=0.5, help="recording length")
    ap.add_argument("--chunk-us", type=int, default=1000, help="events pushed per call (µs)")
    ap.add_argument("--tau-us", type=int, default=5000)
    ap.add_argument("--normalize", default="bin", choices=["none", "bin"])
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=480)
    ap.add_argument("--repeat", type=int, default=3, help="best of N")
    args = ap.parse_args()
    print(f"UVGStream {args.width}x{args.height} tau={args.tau_us}us chunk={args.chunk_us}us "
          f"normalize={args.normalize} numpy {np.__version__}")
    print(f"{'rate Mev/s':>10} {'events':>10} {'bins':>5} {'cpu s':>7} {'wall s':>7} "
          f"{'Mev/s cpu':>10} {'Mev/s wall':>10} {'x realtime':>10}")
    for rate in args.rates:
        events = make_events(rate, args.seconds, args.width, args.height)
        times = [run(events, args.chunk_us, args.tau_us, args.width, args.height, args.normalize)
                 for _ in range(args.repeat)]
        cpu, wall = min(c for c, _, _ in times), min(w for _, w, _ in times)
        n, bins = len(events[2]), times[0][2]
        print(f"{rate:>10g} {n:>10d} {bins:>5d} {cpu:>7.3f} {wall:>7.3f} {n / cpu / 1e6:>10.1f} "
              f"{n / wall / 1e6:>10.1f} {args.seconds / cpu:>10.1f}")


if __name__ == "__main__":
    main()
