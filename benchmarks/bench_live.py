"""`run --realtime` latency against a model slower than the camera (issue 13, item 3).

A model's step is made slower by a fixed sleep (--delays-ms), so one fast model plays every speed
class; each run replays a random recording at its own speed in live mode and reports the step p50,
the latency p50/p99/max from a bin's completion to its flow, the worst latency per second (flat?),
dropped bins, and the goal p99 <= 2τ + 3 × step p50.

    nice -n 10 python benchmarks/bench_live.py --model tiny.onnx --size 64x96 --delays-ms 0 4 12 50
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from evaedge.events import open_events
from evaedge.synth.recording import random_recording
from evaedge.runtime import Runtime, resolve_model_path
from evaedge.runtime.live import SlowRuntime, latency_goal_ms, live_stats
from evaedge.runtime.pipeline import run_recording
from evaedge.runtime.session import SPIN_MODES
from evaedge.runtime.timing import StageTimer


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--model", default=None, help="step model (default: the embedded one)")
    ap.add_argument("--size", default="64x96", help="HxW of the recording (a dynamic model runs there)")
    ap.add_argument("--delays-ms", type=float, nargs="+", default=[0, 4, 12, 50])
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--event-rate", type=float, default=5e4)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--spin", nargs="?", const="always", default="off", choices=SPIN_MODES,
                    help="how onnxruntime's idle worker threads wait (bare --spin: always, busy-waiting "
                    "between steps too; step: only while a step runs)")
    args = ap.parse_args()
    h, w = map(int, args.size.lower().split("x"))
    runtime = Runtime(resolve_model_path(args.model), threads=args.threads, spin=args.spin)
    print(f"{runtime}, {w}x{h}, {args.seconds} s random recording at {args.event_rate:g} ev/s, --realtime")
    print(f"{'delay ms':>8} {'step p50':>9} {'lat p50':>8} {'lat p99':>8} {'max':>8} {'goal':>7} "
          f"{'dropped':>11}  worst per second (ms)")
    with tempfile.TemporaryDirectory(prefix="evaedge-live-") as tmp:
        rec = Path(tmp) / "events.h5"
        random_recording(rec, height=h, width=w, duration_us=int(args.seconds * 1e6),
                         event_rate=args.event_rate)
        for delay_ms in args.delays_ms:
            timer = StageTimer()
            with open_events(rec) as source:
                result = run_recording(SlowRuntime(runtime, delay_ms / 1e3), source, timer=timer,
                                       realtime=True)
            st = live_stats(result, timer.samples["inference"], result.dropped_bins)
            lat = st["latency_ms"]
            per_s = " ".join("-" if v is None else f"{v:.0f}" for v in lat["max_per_second"])
            print(f"{delay_ms:>8g} {st['step_ms']['p50']:>9.1f} {lat['p50']:>8.1f} {lat['p99']:>8.1f} "
                  f"{lat['max']:>8.1f} {latency_goal_ms(st):>7.1f} {st['dropped_bins']:>5}/{st['bins_total']:<5}"
                  f"  {per_s}")


if __name__ == "__main__":
    main()
