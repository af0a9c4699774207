"""Per-bin CPU cost of the streaming UVG builder, in frame passes (issue 13, item 4).

    nice -n 10 python benchmarks/bench_uvg_fixed.py                 # 346x260 and 640x480
    python benchmarks/bench_uvg_fixed.py --sizes 480x640 --rates 0 1 --repeat 5 --builders numpy

Each builder (numpy: evaedge.uvg.UVGStream; c: the C builder of libevaedge.so through
evaedge.native.uvg_native, what FlowStream uses when it is built; scripts/build_c.sh) gets uniform random events in packets of --packet events over --bins bins of τ;
the CPU time of push + flush per emitted bin is divided by the CPU time of one in-place float32 pass
over a frame of the same size (`np.multiply(frame, 1.0001, out=frame)`), measured in the same
process, interleaved with the UVG runs (rounds), medians over rounds. Rate 0 means a near-silent
sensor (one event per bin): the builder's fixed cost per bin. Goal: <= 20 passes per bin.
One core (numpy's kernels used are single-threaded; OMP_NUM_THREADS=1).

Figures, with the CPU and date of each run: docs/benchmarks.md (Streaming UVG).
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from evaedge.uvg import UVGStream  # noqa: E402
from evaedge.native.uvg_native import NativeUVGStream, native_available  # noqa: E402

BUILDERS = {"numpy": UVGStream, "c": NativeUVGStream}


def make_events(rate_mev: float, bins: int, tau_us: int, height: int, width: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    span_us = (bins + 1) * tau_us
    n = max(int(rate_mev * 1e6 * span_us / 1e6), bins + 1)  # at least one event per bin
    t = np.sort(rng.integers(0, span_us, n)).astype(np.int64)
    if rate_mev == 0:
        t = np.arange(bins + 1, dtype=np.int64) * tau_us + tau_us // 2
    n = len(t)
    return (rng.integers(0, width, n).astype(np.uint16), rng.integers(0, height, n).astype(np.uint16),
            t, rng.integers(0, 2, n).astype(np.uint8))


def uvg_cpu_per_bin(builder: str, events, packet: int, tau_us: int, height: int, width: int) -> float:
    x, y, t, p = events
    stream = BUILDERS[builder](0, tau_us, height, width)
    bins = 0
    cpu = time.process_time()
    for lo in range(0, len(t), packet):
        bins += len(stream.push(x[lo:lo + packet], y[lo:lo + packet], t[lo:lo + packet],
                                p[lo:lo + packet]))
    bins += len(stream.flush())
    return (time.process_time() - cpu) / bins


def frame_pass_cpu(height: int, width: int, reps: int = 200) -> float:
    frame = np.ones((height, width), np.float32)
    np.multiply(frame, 1.0001, out=frame)
    cpu = time.process_time()
    for _ in range(reps):
        np.multiply(frame, 1.0001, out=frame)
    return (time.process_time() - cpu) / reps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", nargs="+", default=["260x346", "480x640"], help="HxW")
    ap.add_argument("--rates", type=float, nargs="+", default=[0, 1], help="M events/s (0: silent)")
    ap.add_argument("--bins", type=int, default=200)
    ap.add_argument("--packet", type=int, default=5000, help="events per push")
    ap.add_argument("--tau-us", type=int, default=5000)
    ap.add_argument("--repeat", type=int, default=3, help="interleaved rounds (medians)")
    ap.add_argument("--builders", nargs="+", choices=sorted(BUILDERS), default=None,
                    help="default: numpy, and c when libevaedge.so is built")
    args = ap.parse_args()
    builders = args.builders or (["numpy", "c"] if native_available() else ["numpy"])
    print(f"streaming UVG per-bin CPU, packets of {args.packet} events, {args.bins} bins of "
          f"{args.tau_us} us, normalize=bin, numpy {np.__version__}")
    print(f"{'size':>9} {'Mev/s':>6} {'builder':>7} {'pass ms':>8} {'bin ms':>8} {'passes/bin':>11}")
    for size in args.sizes:
        h, w = map(int, size.lower().split("x"))
        for rate in args.rates:
            events = make_events(rate, args.bins, args.tau_us, h, w)
            passes, per_bin = [], {b: [] for b in builders}
            for _ in range(args.repeat):
                passes.append(frame_pass_cpu(h, w))
                for b in builders:
                    per_bin[b].append(uvg_cpu_per_bin(b, events, args.packet, args.tau_us, h, w))
            for b in builders:
                ratio = float(np.median(np.array(per_bin[b]) / np.array(passes)))
                print(f"{size:>9} {rate:>6g} {b:>7} {np.median(passes) * 1e3:>8.3f} "
                      f"{np.median(per_bin[b]) * 1e3:>8.3f} {ratio:>11.1f}")


if __name__ == "__main__":
    main()
