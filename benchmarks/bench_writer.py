"""`evaedge run` with the flows.h5 writer on its own thread against writing inside the loop.

    python benchmarks/bench_writer.py REC [--model edge] [--rounds 5] [--threads 2]

Runs the whole recording through `run_recording` (read, UVG, model, flows.h5), the two writer
modes interleaved round by round, and prints the median wall time per stepped bin of each, the
real-time factor and the ratio (thread / inline, within each round). Both write the same file
(a test holds it); only where the deflating happens differs.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from machine import cpu_line  # noqa: E402

from evaedge.events import open_events  # noqa: E402
from evaedge.runtime import Runtime, resolve_model_path  # noqa: E402
from evaedge.runtime.outputs import flows_output  # noqa: E402
from evaedge.runtime.pipeline import run_recording  # noqa: E402

MODES = {"thread": True, "inline": False}


def one_run(runtime, rec, out, writer_thread: bool) -> tuple[float, int]:
    with open_events(rec) as source:
        t0 = time.perf_counter()
        flows = flows_output(out, runtime, source, threaded=writer_thread)
        result = run_recording(runtime, source, [flows])
        wall = time.perf_counter() - t0
    os.remove(out)
    return wall, result.bins_stepped


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("recording")
    ap.add_argument("--model", default="edge", help="an embedded model name or an .onnx path")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--threads", type=int, default=None, help="onnxruntime threads (default: cores)")
    args = ap.parse_args()
    runtime = Runtime(resolve_model_path(args.model), threads=args.threads)
    per_bin = {m: [] for m in MODES}
    ratios = []
    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, "flows.h5")
        one_run(runtime, args.recording, out, True)  # warm-up: sessions, caches, page cache
        for _ in range(args.rounds):
            walls = {}
            for mode, threaded in MODES.items():
                wall, bins = one_run(runtime, args.recording, out, threaded)
                walls[mode] = wall
                per_bin[mode].append(wall / bins * 1e3)
            ratios.append(walls["thread"] / walls["inline"])
    tau_ms = runtime.contract.tau_us / 1e3
    print(f"{args.recording}, model {args.model}, onnxruntime threads {runtime.threads}, "
          f"{args.rounds} rounds; {cpu_line()}")
    for mode in MODES:
        ms = statistics.median(per_bin[mode])
        print(f"writer {mode:7s} {ms:7.2f} ms per bin (median), real-time factor {tau_ms / ms:.2f}x")
    print(f"thread / inline wall time: median {statistics.median(ratios):.3f} "
          f"(rounds {', '.join(f'{r:.3f}' for r in ratios)})")


if __name__ == "__main__":
    main()
