"""`run --realtime` latency and drops per session policy, and against a model slower than the camera.

Each run replays a recording (a random one made here, or --recording) at its own speed in live mode
and reports the step p50, the latency p50/p99/max from a bin's completion to its flow, the worst
latency per second (flat?), dropped bins, and the goal p99 <= 2τ + 3 × step p50. `--policies`:
the onnxruntime session settings compared, `auto` (what `evaedge run --realtime` picks when left to
choose: runtime/live_sessions.py) or THREADS:SPIN (e.g. 2:off, 2:step, 1:off, 2:always); the
variants run in turn, round after round (`--rounds`), so that all see the same minutes of a shared
machine. `--delays-ms` makes each step slower by a fixed sleep, so one fast model plays every
speed class.

    nice -n 10 python benchmarks/bench_live.py --model tiny.onnx --size 64x96 --delays-ms 0 4 12 50
    python benchmarks/bench_live.py --model edge --size 260x346 --seconds 20 --event-rate 1e6 \\
        --policies auto 2:off 2:step 1:off --rounds 3
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

from machine import cpu_line  # benchmarks/machine.py
from evaedge.events import open_events
from evaedge.synth.recording import random_recording
from evaedge.runtime import Runtime, resolve_model_path
from evaedge.runtime.live import SlowRuntime, latency_goal_ms, live_stats
from evaedge.runtime.live_sessions import LiveSessions, session_report
from evaedge.runtime.pipeline import run_recording
from evaedge.runtime.timing import StageTimer


def make_runtime(model: str, policy: str):
    """`auto` -> LiveSessions; THREADS:SPIN -> one Runtime with that setting."""
    if policy == "auto":
        return LiveSessions(model)
    threads, _, spin = policy.partition(":")
    return Runtime(model, threads=int(threads), spin=spin or "off")


def one_run(runtime, rec: Path, delay_ms: float) -> dict:
    timer = StageTimer()
    model = SlowRuntime(runtime, delay_ms / 1e3) if delay_ms else runtime
    with open_events(rec) as source:
        result = run_recording(model, source, timer=timer, realtime=True)
    return live_stats(result, timer.samples["inference"], result.dropped_bins, session_report(runtime))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--model", default=None, help="step model (default: the embedded one)")
    ap.add_argument("--recording", default=None, help="replay this recording (default: a random one)")
    ap.add_argument("--size", default="64x96", help="HxW of the random recording (a dynamic model runs there)")
    ap.add_argument("--delays-ms", type=float, nargs="+", default=[0])
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--event-rate", type=float, default=5e4)
    ap.add_argument("--policies", nargs="+", default=["1:off"], help="auto or THREADS:SPIN (module notes)")
    ap.add_argument("--rounds", type=int, default=1)
    args = ap.parse_args()
    model = resolve_model_path(args.model)
    print(f"{model}, --realtime; {cpu_line()}")
    print(f"{'policy':>7} {'delay':>5} {'step p50':>9} {'lat p50':>8} {'lat p99':>8} {'max':>7} {'goal':>6} "
          f"{'dropped':>11} {'load':>4}  session")
    with tempfile.TemporaryDirectory(prefix="evaedge-live-") as tmp:
        rec = Path(args.recording) if args.recording else Path(tmp) / "events.h5"
        if not args.recording:
            h, w = map(int, args.size.lower().split("x"))
            random_recording(rec, height=h, width=w, duration_us=int(args.seconds * 1e6),
                             event_rate=args.event_rate)
        runtimes = {p: make_runtime(model, p) for p in args.policies}
        rows = {}
        for r in range(args.rounds):
            order = args.policies if r % 2 == 0 else args.policies[::-1]
            for policy in order:
                for delay_ms in args.delays_ms:
                    st = one_run(runtimes[policy], rec, delay_ms)
                    rows.setdefault((policy, delay_ms), []).append(st)
                    print_row(policy, delay_ms, st)
        if args.rounds > 1:
            print("medians over rounds:")
            for (policy, delay_ms), runs in rows.items():
                print_median(policy, delay_ms, runs)


def print_row(policy: str, delay_ms: float, st: dict) -> None:
    import os

    lat = st["latency_ms"]
    print(f"{policy:>7} {delay_ms:>5g} {st['step_ms']['p50']:>9.1f} {lat['p50']:>8.1f} {lat['p99']:>8.1f} "
          f"{lat['max']:>7.1f} {latency_goal_ms(st):>6.1f} {st['dropped_bins']:>5}/{st['bins_total']:<5} "
          f"{os.getloadavg()[0]:>4.1f}  {st['session']['chosen']}", flush=True)


def print_median(policy: str, delay_ms: float, runs: list[dict]) -> None:
    med = lambda f: float(np.median([f(s) for s in runs]))  # noqa: E731
    print(f"{policy:>7} {delay_ms:>5g} {med(lambda s: s['step_ms']['p50']):>9.1f} "
          f"{med(lambda s: s['latency_ms']['p50']):>8.1f} {med(lambda s: s['latency_ms']['p99']):>8.1f} "
          f"{med(lambda s: s['latency_ms']['max']):>7.1f} {med(latency_goal_ms):>6.1f} "
          f"{med(lambda s: s['dropped_bins']):>5.0f}/{runs[0]['bins_total']:<5}")


if __name__ == "__main__":
    main()
