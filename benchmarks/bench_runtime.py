"""Speed goals of issue 5, item 5, measured in one process (needs the export extra: torch, onnx).

(a) onnxruntime step vs PyTorch eager step, same `dsec` model (random weights), same threads:
    goal ORT >= 1.3x faster.
(b) achieved MAC rate of the ORT step as a fraction of a float32 numpy matmul measured in the
    same process, `dsec` preset at 240x320 (the graph input is 256x320: sizes are multiples of 32)
    and 480x640: goal >= 45%.
(c) `run_recording` (read + UVG + step + flows.h5 write) per bin vs the pure step time: <= 1.15x.
(d) peak RSS of `evaedge run` (a subprocess) with the `dsec` model at 480x640, on a recording and
    on one 10x longer: <= 400 MB both.

Latency protocol: >= 10 warm-up steps, a real rollout (states evolve, resets at
window ends), variants interleaved round by round because the machine is shared; p50 reported.

    nice -n 10 python benchmarks/bench_runtime.py --threads 2 --steps 40 --rounds 3 --json bench.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np


def parse_args():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--threads", type=int, default=None, help="intra-op threads (default: physical cores)")
    ap.add_argument("--steps", type=int, default=40, help="timed steps per variant per round")
    ap.add_argument("--rounds", type=int, default=3, help="interleaved rounds (ORT, torch, matmul)")
    ap.add_argument("--warmup", type=int, default=10)
    ap.add_argument("--sizes", default="256x320,480x640", help="graph input sizes for (a)/(b)")
    ap.add_argument("--run-bins", type=int, default=60, help="bins in the (c) recording")
    ap.add_argument("--rss-seconds", type=float, default=0.25,
                    help="(d) recording length; the long one is 10x this")
    ap.add_argument("--event-rate", type=float, default=2e6, help="events/s in generated recordings")
    ap.add_argument("--skip", default="", help="comma list to skip: o (session options),a,b,c,d")
    ap.add_argument("--workdir", default="/tmp/evaedge-bench", help="exported models and recordings")
    ap.add_argument("--json", default=None, help="write all figures here")
    return ap.parse_args()


# -- models ---------------------------------------------------------------------------------------

def dsec_model():
    import torch

    from evaedge.models import EvaFlow, get_preset

    torch.manual_seed(0)
    return EvaFlow(get_preset("dsec")).eval()


def exported(model, workdir: Path, height: int, width: int) -> Path:
    """The dsec step graph at height x width (exported once, then reused from workdir)."""
    from evaedge.export import export_model

    path = workdir / f"dsec_{height}x{width}.onnx"
    if not path.exists():
        t = time.perf_counter()
        rep = export_model(model, path, height=height, width=width)
        print(f"  exported {path.name} in {time.perf_counter() - t:.0f} s, parity "
              f"{rep.max_parity_px:.2e} px, {rep.nodes_after} nodes", flush=True)
    return path


def rollout_bins(n: int, height: int, width: int, seed: int = 0) -> list[np.ndarray]:
    """Sparse, per-bin-normalised-like inputs (about 10% non-zero), as a real stream gives."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        b = rng.standard_normal((height, width)).astype(np.float32)
        b[rng.random((height, width)) > 0.1] = 0
        out.append(b)
    return out


# -- (a) and (b) ----------------------------------------------------------------------------------

def time_ort(rt, bins, n_window, warmup) -> list[float]:
    h, w = bins[0].shape
    state = rt.initial_state(h, w)
    times = []
    for k in range(warmup + len(bins)):
        b = bins[k % len(bins)]
        t = time.perf_counter()
        _, state = rt.step(b, state, reset=k % (n_window - 1) == 0)
        if k >= warmup:
            times.append(time.perf_counter() - t)
    return times


def time_torch(model, bins, n_window, warmup) -> list[float]:
    import torch

    h, w = bins[0].shape
    tensors = [torch.from_numpy(b).view(1, 1, h, w) for b in bins]
    times = []
    with torch.inference_mode():
        state = model.initial_state(1, h, w)
        for k in range(warmup + len(bins)):
            reset = torch.full((1,), 1.0 if k % (n_window - 1) == 0 else 0.0)
            t = time.perf_counter()
            _, state = model.step(tensors[k % len(tensors)], state, reset)
            if k >= warmup:
                times.append(time.perf_counter() - t)
    return times


def goal_ab(model, args, workdir, threads) -> list[dict]:
    import torch

    from evaedge.runtime import Runtime
    from evaedge.runtime.profile import matmul_gmacs, percentiles_ms

    torch.set_num_threads(threads)
    results = []
    for size in args.sizes.split(","):
        h, w = (int(v) for v in size.split("x"))
        rt = Runtime(exported(model, workdir, h, w), threads=threads)
        bins = rollout_bins(args.steps, h, w)
        ort_t, torch_t, mm = [], [], []
        for r in range(args.rounds):
            ort_t += time_ort(rt, bins, model.config.bins, args.warmup)
            torch_t += time_torch(model, bins, model.config.bins, args.warmup)
            mm.append(matmul_gmacs(0.6))
            print(f"  {size} round {r + 1}: ORT p50 {np.median(ort_t) * 1e3:.1f} ms, torch p50 "
                  f"{np.median(torch_t) * 1e3:.1f} ms, matmul {mm[-1]:.0f} GMAC/s", flush=True)
        macs = rt.contract.macs_at(h, w)
        ort_s, torch_s = percentiles_ms(ort_t), percentiles_ms(torch_t)
        achieved = macs / (ort_s["p50"] / 1e3) / 1e9
        results.append(dict(size=size, threads=threads, macs_per_step=macs, ort_ms=ort_s,
                            torch_ms=torch_s, speedup=torch_s["p50"] / ort_s["p50"],
                            achieved_gmacs=achieved, matmul_gmacs=max(mm),
                            matmul_gmacs_rounds=mm, matmul_fraction=achieved / max(mm),
                            matmul_fraction_best_step=macs / (ort_s["min"] / 1e3) / 1e9 / max(mm)))
    return results


# -- session options (why Runtime uses what it uses) ----------------------------------------------

def goal_options(model, args, workdir, threads) -> list[dict]:
    """Step p50 for the session variants Runtime could use, interleaved, at the first size."""
    import onnxruntime as ort

    from evaedge.runtime import Runtime
    from evaedge.runtime import session as sess

    size = args.sizes.split(",")[0]
    h, w = (int(v) for v in size.split("x"))
    path = exported(model, workdir, h, w)
    variants = {f"threads={t}": dict(threads=t) for t in sorted({1, threads})}
    variants["parallel executor"] = dict(threads=threads, parallel=True)
    variants["spinning on"] = dict(threads=threads, spin=True)
    bins = rollout_bins(max(args.steps // 2, 10), h, w)
    times = {k: [] for k in variants}
    for _ in range(args.rounds):
        for name, v in variants.items():
            rt = Runtime(path, threads=v["threads"], spin=v.get("spin", False))
            if v.get("parallel"):
                opts = sess.session_options(v["threads"])
                opts.execution_mode = ort.ExecutionMode.ORT_PARALLEL
                rt.session = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
            times[name] += time_ort(rt, bins, model.config.bins, args.warmup)
    out = []
    for name, t in times.items():
        out.append(dict(variant=name, size=size, p50_ms=float(np.median(t)) * 1e3))
        print(f"  {size} {name}: step p50 {out[-1]['p50_ms']:.1f} ms", flush=True)
    return out


# -- (c) ------------------------------------------------------------------------------------------

def goal_c(model, args, workdir, threads) -> dict:
    from evaedge.events import open_events
    from evaedge.runtime import Runtime
    from evaedge.runtime.outputs import flows_output
    from evaedge.runtime.pipeline import run_recording
    from evaedge.synth.recording import random_recording
    from evaedge.runtime.timing import StageTimer

    h, w = 480, 640
    rt = Runtime(exported(model, workdir, h, w), threads=threads)
    tau = rt.contract.tau_us
    rec = workdir / f"random_{h}x{w}_{args.run_bins}bins.h5"
    if not rec.exists():
        random_recording(rec, height=h, width=w, duration_us=(args.run_bins + 1) * tau,
                         event_rate=args.event_rate)
    bins = rollout_bins(args.run_bins, h, w)
    step_runs, run_runs = [], []
    for _ in range(args.rounds):
        step_runs.append(float(np.mean(time_ort(rt, bins, rt.contract.bins_per_window, args.warmup))))
        timer = StageTimer()
        with open_events(rec) as source:
            flows = flows_output(workdir / "flows_c.h5", rt, source, timer=timer)
            res = run_recording(rt, source, [flows], timer=timer)
        run_runs.append(res.wall_s / res.bins_stepped)
        print(f"  run {res.bins_stepped} bins: {run_runs[-1] * 1e3:.1f} ms/bin end to end, pure step "
              f"{step_runs[-1] * 1e3:.1f} ms/bin", flush=True)
    stages = {k: float(np.sum(v)) / res.bins_stepped * 1e3 for k, v in timer.samples.items()}
    ratios = [r / s for r, s in zip(run_runs, step_runs)]
    return dict(size=f"{h}x{w}", bins=res.bins_stepped, run_ms_per_bin=run_runs, step_ms_per_bin=step_runs,
                ratio=float(np.median(ratios)), ratios=ratios, stage_ms_per_bin_last=stages)


# -- (d) ------------------------------------------------------------------------------------------

_HWM_LAUNCHER = (
    "import atexit, os, sys\n"
    "def _hwm():\n"
    "    kb = [l.split()[1] for l in open('/proc/self/status') if l.startswith('VmHWM')][0]\n"
    "    open(os.environ['EVAEDGE_HWM_FILE'], 'w').write(kb)\n"
    "atexit.register(_hwm)\n"
    "sys.argv = ['evaedge'] + sys.argv[1:]\n"
    "from evaedge.cli import main\n"
    "main()\n")


def peak_rss_mb(args: list[str], workdir: Path) -> tuple[float, float, int]:
    """(peak RSS MB, wall s, return code) of `evaedge ARGS` in a child process.

    Read as VmHWM of the child's own address space at exit: getrusage/wait4's ru_maxrss would
    include this (large, torch-holding) parent's RSS copied into the child at fork."""
    hwm = workdir / "hwm.txt"
    hwm.unlink(missing_ok=True)
    t = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", _HWM_LAUNCHER, *args], stdout=subprocess.DEVNULL,
                          stderr=subprocess.PIPE, env={**os.environ, "EVAEDGE_HWM_FILE": str(hwm)})
    wall = time.perf_counter() - t
    return int(hwm.read_text()) / 1024, wall, proc.returncode


def goal_d(model, args, workdir, threads) -> list[dict]:
    from evaedge.synth.recording import random_recording

    onnx_path = exported(model, workdir, 480, 640)
    out = []
    for seconds in (args.rss_seconds, 10 * args.rss_seconds):
        rec = workdir / f"random_480x640_{seconds:g}s.h5"
        if not rec.exists():
            random_recording(rec, height=480, width=640, duration_us=int(seconds * 1e6),
                             event_rate=args.event_rate, seed=2)
        cmd = ["run", str(rec), "--model", str(onnx_path), "-o", str(workdir / "flows_d.h5"),
               "--threads", str(threads)]
        rss, wall, rc = peak_rss_mb(cmd, workdir)
        print(f"  evaedge run on {seconds:g} s ({os.path.getsize(rec) / 1e6:.0f} MB file): peak RSS "
              f"{rss:.0f} MB, {wall:.0f} s, exit {rc}", flush=True)
        out.append(dict(seconds=seconds, file_mb=os.path.getsize(rec) / 1e6, peak_rss_mb=rss,
                        wall_s=wall, returncode=rc))
    return out


def main() -> None:
    args = parse_args()
    import onnxruntime
    import torch

    from evaedge.runtime.session import physical_cores

    threads = args.threads or physical_cores()
    workdir = Path(args.workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    skip = set(filter(None, args.skip.split(",")))
    model = dsec_model()
    report = dict(versions=dict(python=platform.python_version(), torch=torch.__version__,
                                onnxruntime=onnxruntime.__version__, numpy=np.__version__),
                  threads=threads, cpu_count=os.cpu_count(), load_avg_start=os.getloadavg())
    if "o" not in skip:
        print("session options", flush=True)
        report["options"] = goal_options(model, args, workdir, threads)
    if not skip & {"a", "b"}:
        print("(a)/(b) ORT vs torch eager, MAC rate", flush=True)
        report["ab"] = goal_ab(model, args, workdir, threads)
    if "c" not in skip:
        print("(c) run end to end vs pure step", flush=True)
        report["c"] = goal_c(model, args, workdir, threads)
    if "d" not in skip:
        print("(d) peak RSS of evaedge run", flush=True)
        report["d"] = goal_d(model, args, workdir, threads)
    report["load_avg_end"] = os.getloadavg()
    print_summary(report)
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=2))


def print_summary(report: dict) -> None:
    print(f"\nsummary (threads {report['threads']}, load avg {report['load_avg_start'][0]:.1f} -> "
          f"{report['load_avg_end'][0]:.1f}):")
    for o in report.get("options", []):
        print(f"options {o['size']} {o['variant']}: step p50 {o['p50_ms']:.1f} ms")
    for r in report.get("ab", []):
        print(f"(a) {r['size']}: ORT p50 {r['ort_ms']['p50']:.1f} ms vs torch eager "
              f"{r['torch_ms']['p50']:.1f} ms -> {r['speedup']:.2f}x (goal >= 1.3x)")
        print(f"(b) {r['size']}: {r['macs_per_step'] / 1e9:.2f} GMAC/step, "
              f"{r['achieved_gmacs']:.1f} GMAC/s = {100 * r['matmul_fraction']:.0f}% of matmul "
              f"{r['matmul_gmacs']:.0f} GMAC/s (goal >= 45%; best step: "
              f"{100 * r['matmul_fraction_best_step']:.0f}%)")
    if "c" in report:
        c = report["c"]
        print(f"(c) {c['size']}: run/step per bin = {c['ratio']:.3f} (goal <= 1.15); stages "
              + ", ".join(f"{k} {v:.2f}" for k, v in c["stage_ms_per_bin_last"].items())
              + " ms/bin")
    for d in report.get("d", []):
        print(f"(d) {d['seconds']:g} s recording: peak RSS {d['peak_rss_mb']:.0f} MB (goal <= 400)")


if __name__ == "__main__":
    main()
