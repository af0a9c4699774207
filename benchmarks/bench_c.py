"""C runtime speed (issue 7, item 5), measured by runtime/build/bench_c:

(1) the C UVG builder's event throughput on one core at 640x480 (goal >= 150 M events/s), on
    (a) uniformly random pixels, the cache-unfriendly worst case, and (b) a 640x480 synthetic
    recording (`evaedge synth`: moving textured shapes) replayed from an EVEDGEB1 dump; and
    (c) whether one core keeps up with a 150 Mev/s sensor, bin writes included: uniform events at
    150 Mev/s of sensor time (750k events per 5 ms bin), events/s of the whole builder;
(2) the C per-bin overhead beside the ONNX step: step_ns (bin write, pad, Run, crop) minus ort_ns
    (onnxruntime's Run), as a share of the step (goal <= 5%).

"One core" is the thread's CPU time (CLOCK_THREAD_CPUTIME_ID), so other load on a shared machine
does not count against the builder; wall-clock figures are printed beside it.

    nice -n 10 python benchmarks/bench_c.py [--model M.onnx] [--rounds 5] [--bins 40] [--threads 2]

Model for (2): --model, else evaedge/assets/default.onnx, else the `small` preset with random
weights exported with dynamic H/W (needs the export extra). Builds with scripts/build_c.sh first.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
BENCH = REPO / "runtime" / "build" / "bench_c"
HEIGHT, WIDTH = 480, 640
UVG_GOAL_MEV_S = 150.0
OVERHEAD_GOAL_PCT = 5.0


def parse_lines(text: str) -> dict[str, str]:
    out = {}
    for line in text.splitlines():
        for token in line.split("(")[0].split():
            key, _, value = token.partition("=")
            if value:
                out[key] = value
    return out


def run_bench(args: list[str]) -> dict[str, str]:
    done = subprocess.run([str(BENCH), *args], capture_output=True, text=True)
    sys.stdout.write(done.stdout)
    if done.returncode:
        sys.exit(f"bench_c failed: {done.stderr.strip()}")
    return parse_lines(done.stdout)


def synth_dump(work: Path) -> Path:
    """A 0.4 s 640x480 synthetic recording as an EVEDGEB1 dump (cached in `work`)."""
    from evaedge.events.bindump import write_bindump
    from evaedge.events.dsec import DsecReader
    from evaedge.synth.recording import SynthConfig, synthesize

    dump = work / "synth_640x480.bin"
    if not dump.exists():
        print("making a 0.4 s 640x480 synthetic recording ...", flush=True)
        result = synthesize(work / "synth", SynthConfig(seconds=0.4, height=HEIGHT, width=WIDTH,
                                                        seed=3, motion="mixed"))
        with DsecReader(result.events_path) as src:
            write_bindump(dump, src.read_all())
    return dump


def bench_model(work: Path, given: str | None) -> Path:
    if given:
        return Path(given)
    default = REPO / "evaedge" / "assets" / "default.onnx"
    if default.exists():
        return default
    path = work / "small_dynamic.onnx"
    if not path.exists():
        print("exporting the `small` preset (random weights, dynamic H/W) ...", flush=True)
        import torch

        from evaedge.export import export_step_graph
        from evaedge.models import EvaFlow, get_preset, save_checkpoint

        torch.manual_seed(0)
        save_checkpoint(work / "small.pt", EvaFlow(get_preset("small")), {"data": "random", "step": 0})
        export_step_graph(work / "small.pt", path, dynamic=True)
    return path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", help="step graph for the per-bin overhead (default: see above)")
    ap.add_argument("--rounds", type=int, default=5, help="UVG rounds after one warm-up round")
    ap.add_argument("--bins", type=int, default=40, help="stream frames timed (after 5 warm-up)")
    ap.add_argument("--threads", type=int, default=0, help="onnxruntime intra-op threads (0: default)")
    ap.add_argument("--work", default=None, help="folder for the recording and model (cached)")
    args = ap.parse_args()
    subprocess.run([str(REPO / "scripts" / "build_c.sh")], check=True)
    work = Path(args.work or Path(tempfile.gettempdir()) / "evaedge_bench_c")
    work.mkdir(parents=True, exist_ok=True)
    common = ["--rounds", str(args.rounds), "--width", str(WIDTH), "--height", str(HEIGHT)]

    print("\n== (1a) UVG builder, uniformly random pixels, 20 Mev/s ==")
    uniform = run_bench(common + ["--rate", "20"])
    print("\n== (1b) UVG builder, 640x480 synthetic recording ==")
    dump = synth_dump(work)
    recorded = run_bench(common + ["--events-file", str(dump)])
    print("\n== (1c) UVG builder with its bin writes, a 150 Mev/s sensor ==")
    fast = run_bench(common + ["--rate", "150", "--events", "15000000"])
    print("\n== (2) per-bin overhead beside the ONNX step ==")
    model = bench_model(work, args.model)
    stream = run_bench(["--rounds", "1", "--events-file", str(dump), "--model", str(model),
                        "--bins", str(args.bins), "--threads", str(args.threads)])

    print("\n== summary ==")
    for name, r in (("uniform", uniform), ("synthetic", recorded)):
        rate = float(r["uvg_accumulate_mev_s_cpu"])
        print(f"UVG accumulate, {name}: {rate:.1f} M events/s on one core (goal >= {UVG_GOAL_MEV_S:.0f}: "
              f"{'met' if rate >= UVG_GOAL_MEV_S else 'NOT met'}); bin write "
              f"{float(r['uvg_bin_write_ms_cpu']):.3f} ms CPU per bin")
    total = float(fast["uvg_total_mev_s_cpu"])
    print(f"UVG builder with bin writes at a 150 Mev/s sensor rate: {total:.1f} M events/s on one core "
          f"({'keeps up' if total >= UVG_GOAL_MEV_S else 'does NOT keep up'})")
    pct = float(stream["stream_overhead_pct"])
    print(f"per-bin overhead: {float(stream['stream_overhead_ms_mean']):.3f} ms beside a "
          f"{float(stream['stream_ort_step_ms_mean']):.2f} ms ONNX step = {pct:.2f}% (goal <= "
          f"{OVERHEAD_GOAL_PCT:.0f}%: {'met' if pct <= OVERHEAD_GOAL_PCT else 'NOT met'}); model {model.name}")


if __name__ == "__main__":
    main()
