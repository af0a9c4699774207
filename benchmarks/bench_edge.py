"""Step latency per model and precision beside this CPU's float32 matmul rate (issue 13, item 5).

For each model (an embedded one by name: `default`, `edge`, ...; or any .onnx) and precision, at
288x352 (a DAVIS346 padded to /32) and 480x640: p50/p99 of the onnxruntime step over a real rollout
(states fed back, reset at window ends), bins/s, the real-time factor at τ = 5 ms, and the p99 step
expressed in G matmul-MACs (p99 seconds × the float32 numpy matmul rate of the same process: the
issue's budget for `edge` is 0.55 G at 288x352). Variants are interleaved round by round (the
machine is shared). Each round measures the matmul rate first (best of 0.4 s), so the ratio pairs
a round's p99 with the rate of the same minutes: the table gives the median over rounds of that
paired ratio, and beside it the pooled one (p99 of every round's steps together × the best rate of
any round: the pessimistic figure, where one noisy minute sets the p99).

    nice -n 10 python benchmarks/bench_edge.py                           # default (+ edge if embedded)
    python benchmarks/bench_edge.py --models default edge my.onnx --precisions fp32 int8 --md table.md
    python benchmarks/bench_edge.py --models edge --sizes 288x352 --spin off step always --pace-ms 5

A precision other than the model file's own is looked up beside it (NAME_int8.onnx, NAME-int8.onnx,
NAME.int8.onnx); a missing variant is listed as skipped, never guessed. A fixed-size model runs at
its own size only. Needs only the runtime (onnxruntime, numpy): no torch.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from machine import cpu_line, pin_blas_threads  # benchmarks/machine.py

pin_blas_threads(default=2)  # numpy's matmul gets the steps' thread count

import numpy as np  # noqa: E402
from evaedge.runtime import Runtime  # noqa: E402
from evaedge.runtime.profile import matmul_gmacs  # noqa: E402
from evaedge.runtime.session import SPIN_MODES  # noqa: E402
from evaedge.runtime.timing import percentiles_ms  # noqa: E402

ASSETS = Path(__file__).resolve().parents[1] / "evaedge" / "assets"
# --spin names -> Runtime spin modes ("on" and "both" as the earlier rounds' commands meant them)
SPIN_ALIASES = {**{mode: [mode] for mode in SPIN_MODES}, "on": ["always"], "both": ["off", "always"]}
SPIN_CHOICES = tuple(SPIN_ALIASES)
TAU_US = 5000


def parse_args():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--models", nargs="+", default=None,
                    help="embedded model names or .onnx paths (default: every embedded model)")
    ap.add_argument("--precisions", nargs="+", default=["fp32"], help="e.g. fp32 int8")
    ap.add_argument("--sizes", nargs="+", default=["288x352", "480x640"], help="HxW (dynamic models)")
    ap.add_argument("--steps", type=int, default=30, help="timed steps per variant per round")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--warmup", type=int, default=5)
    ap.add_argument("--threads", type=int, default=2, help="intra-op threads (and numpy's BLAS threads)")
    ap.add_argument("--clock", choices=("wall", "cpu"), default="wall",
                    help="cpu: this thread's CPU time (steps and matmul; use with --threads 1 on a "
                    "shared machine, where wall-clock p99 measures the neighbours)")
    ap.add_argument("--spin", nargs="+", choices=SPIN_CHOICES, default=["off"],
                    help="how onnxruntime's idle worker threads wait (Runtime(spin=MODE)): off "
                    "(sleep), always (busy-wait, also between steps), step (only while a step runs); several: "
                    "each model once per mode, interleaved. Earlier rounds' names: on = always, "
                    "both = off always")
    ap.add_argument("--pace-ms", type=float, default=0.0,
                    help="start a step every PACE ms, as bins arrive from a camera (τ = 5), instead of "
                    "back to back: what spinning costs between steps shows in the cores-busy column")
    ap.add_argument("--json", default=None, help="write every figure here")
    ap.add_argument("--md", default=None, help="write the markdown table here")
    return ap.parse_args()


def resolve(spec: str) -> Path | None:
    """An embedded model by name (evaedge/assets/NAME.onnx) or a path."""
    path = Path(spec)
    if path.suffix == ".onnx" or path.exists():
        return path if path.is_file() else None
    embedded = ASSETS / f"{spec}.onnx"
    return embedded if embedded.is_file() else None


def variant(path: Path, precision: str, own: str) -> Path | None:
    if precision == own:
        return path
    for name in (f"{path.stem}_{precision}.onnx", f"{path.stem}-{precision}.onnx",
                 f"{path.stem}.{precision}.onnx"):
        if (path.parent / name).is_file():
            return path.parent / name
    return None


def sizes_for(rt: Runtime, sizes: list[str]) -> list[tuple[int, int]]:
    c = rt.contract
    if not c.dynamic:
        return [(c.height, c.width)]
    return [tuple(map(int, s.lower().split("x"))) for s in sizes]


def timed_steps(rt: Runtime, height: int, width: int, steps: int, warmup: int, clock,
                pace_s: float = 0.0) -> tuple[list[float], float]:
    """Step times (s) of a rollout on random bins, resets every bins_per_window − 1 steps, a step
    started every `pace_s` (0: back to back); and the process's CPU cores busy over the timed steps."""
    rng = np.random.default_rng(0)
    bins = rng.standard_normal((8, height, width)).astype(np.float32)
    state = rt.initial_state(height, width)
    period = rt.contract.bins_per_window - 1
    for k in range(warmup):
        _, state = rt.step(bins[k % len(bins)], state, reset=k % period == 0)
    times = []
    cpu0, wall0 = time.process_time(), time.perf_counter()
    for k in range(warmup, warmup + steps):
        if pace_s:
            time.sleep(max(0.0, wall0 + (k - warmup + 1) * pace_s - time.perf_counter()))
        t = clock()
        _, state = rt.step(bins[k % len(bins)], state, reset=k % period == 0)
        times.append(clock() - t)
    busy = (time.process_time() - cpu0) / max(time.perf_counter() - wall0, 1e-9)
    return times, busy


def main() -> None:
    args = parse_args()
    specs = args.models or sorted(p.stem for p in ASSETS.glob("*.onnx"))
    variants, skipped = [], []
    for spec in specs:
        path = resolve(spec)
        if path is None:
            skipped.append(f"{spec}: no such model (embedded names: "
                           f"{', '.join(sorted(p.stem for p in ASSETS.glob('*.onnx')))})")
            continue
        own = Runtime(path, threads=1).contract.precision
        for precision in args.precisions:
            found = variant(path, precision, own)
            if found is None:
                skipped.append(f"{spec} {precision}: no {precision} variant beside {path} "
                               f"(make one with `evaedge export --precision {precision}`)")
            else:
                for spin in dict.fromkeys(m for name in args.spin for m in SPIN_ALIASES[name]):
                    variants.append((spec, precision, Runtime(found, threads=args.threads, spin=spin)))
    rounds = {}  # (spec, precision, spin, size) -> [(step seconds of a round, matmul GMAC/s, cores busy)]
    clock = time.thread_time if args.clock == "cpu" else time.perf_counter
    rates = []
    for _ in range(args.rounds):
        rates.append(matmul_gmacs(0.4, clock=clock))
        for spec, precision, rt in variants:
            for h, w in sizes_for(rt, args.sizes):
                times, busy = timed_steps(rt, h, w, args.steps, args.warmup, clock, args.pace_ms / 1e3)
                rounds.setdefault((spec, precision, rt.spin_mode, f"{h}x{w}"), []).append(
                    (times, rates[-1], busy))
    matmul = max(rates, default=0.0)
    rows = [row(key, per_round, matmul) for key, per_round in rounds.items()]
    cpu = cpu_line()
    table = markdown(rows, matmul, cpu, variants[0][2].threads if variants else 0, args.clock,
                     args.pace_ms)
    print(table)
    for line in skipped:
        print(f"skipped: {line}")
    if args.md:
        Path(args.md).write_text(table + "\n")
    if args.json:
        Path(args.json).write_text(json.dumps(dict(rows=rows, matmul_gmacs=matmul, cpu=cpu,
                                                   skipped=skipped), indent=2))


def row(key, per_round, matmul: float) -> dict:
    """One table row from a variant's rounds [(step seconds, the round's matmul GMAC/s, cores busy)]."""
    spec, precision, spin, size = key
    st = percentiles_ms([t for times, _, _ in per_round for t in times])
    paired = [percentiles_ms(times)["p99"] / 1e3 * rate for times, rate, _ in per_round]
    bins_per_s = 1e3 / st["mean"]
    return dict(model=spec, precision=precision, spin=spin, size=size, p50_ms=st["p50"], p99_ms=st["p99"],
                bins_per_s=bins_per_s, realtime_factor=bins_per_s * TAU_US / 1e6,
                p99_matmul_gmacs=float(np.median(paired)), p99_matmul_gmacs_rounds=paired,
                p99_matmul_gmacs_pooled=st["p99"] / 1e3 * matmul, n=st["n"],
                cores_busy=float(np.median([busy for _, _, busy in per_round])))


def markdown(rows, matmul: float, cpu: str, threads: int, clock: str = "wall", pace_ms: float = 0.0) -> str:
    out = ["| model | precision | input | step p50 ms | step p99 ms | p99 in G matmul-MACs "
           "(median of rounds) | pooled | bins/s | real-time factor (τ = 5 ms) | CPU cores busy |",
           "|---|---|---|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        out.append(f"| {r['model']} | {r['precision'] + ('' if r['spin'] == 'off' else ' spin ' + r['spin'])} | {r['size']} | {r['p50_ms']:.1f} | {r['p99_ms']:.1f} | "
                   f"{r['p99_matmul_gmacs']:.2f} | {r['p99_matmul_gmacs_pooled']:.2f} | "
                   f"{r['bins_per_s']:.0f} | {r['realtime_factor']:.2f}x | {r['cores_busy']:.2f} |")
    out.append(f"\nfloat32 matmul {matmul:.1f} GMAC/s in the same process (best round); {threads} threads; "
               f"{'CPU time of the calling thread' if clock == 'cpu' else 'wall clock'}; "
               f"{f'a step every {pace_ms:g} ms' if pace_ms else 'steps back to back'}; step p50/p99 "
               f"pooled over rounds; CPU cores busy: the process's CPU time over the timed steps' wall "
               f"time (median of rounds); {cpu}")
    return "\n".join(out)


if __name__ == "__main__":
    main()
