"""int8 per layer and per recipe against fp32 (issue 13, item 2); needs the export extra, not torch.

Sections (--sections; both by default):
  layers   one conv quantized at a time (and per group): final-bin EPE vs ground truth and mean
           |flow - fp32| on a validation synth (mixed, seed 1100), still-background |flow| on a
           still-camera synth (objects, seed 1101), and the step time ratio vs fp32
  recipes  fp32, the pre-issue-13 recipe (MinMax ranges, every conv), the shipped one
           (evaedge.export.quantize: percentile ranges, ConvGRU convs of all but the coarsest
           level), the same convs in QOperator format, and every conv (percentile, QOperator):
           final-bin EPE on an unseen synth (mixed, seed 1000), still-background |flow| on an
           unseen still-camera synth (objects, seed 1004) and on a real still-camera recording
           (sample.aedat4, if present), and the step time ratio
  nodes    where the time goes: onnxruntime's profile (one thread) of fp32, the shipped int8 and
           every conv int8, per operator type per step: what onnxruntime fused the QDQ convs into
           (QLinearConv), what the Quantize/Dequantize/Transpose nodes around them cost, and the
           fp32 nodes int8 leaves untouched

Timing: every variant in one process, one onnxruntime thread, CPU time of the calling thread
(robust to other load), variants interleaved step by step; the ratio is the median over rounds of
fp32/variant per-round medians. Prints the CPU model, its SIMD flags and the load average.

    nice -n 5 python benchmarks/bench_int8.py --model default --sections recipes --rounds 7
    nice -n 5 python benchmarks/bench_int8.py --model edge --height 256 --width 320
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import onnx
from onnxruntime.quantization import QuantFormat

from machine import cpu_line  # benchmarks/machine.py
from evaedge.onnx.embedded import embedded_model_path, is_model_name
from evaedge.export.calibration import recording_bins, still_bins, synth_bins
from evaedge.export.parity import iter_steps, rollout, window_resets
from evaedge.export.quantize import (CALIBRATION_BINS, PERCENTILE, STILL_BINS, _quantize,
                                     calibration_windows, int8_convs, still_pixels)
from evaedge.runtime import Runtime

REAL_STILL = Path(__file__).resolve().parents[2] / "shared/data/real/dvxplorer-aedat4-tonic/sample.aedat4"


def parse_args():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--model", default="default", help="an fp32 step graph: embedded name or .onnx")
    ap.add_argument("--height", type=int, default=256)
    ap.add_argument("--width", type=int, default=320)
    ap.add_argument("--sections", default="layers,recipes")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--steps", type=int, default=15, help="timed steps per variant per round")
    ap.add_argument("--seconds", type=float, default=1.0, help="recipes: length of the eval synths")
    ap.add_argument("--real", type=Path, default=REAL_STILL, help="a real still-camera recording")
    return ap.parse_args()


class Bench:
    def __init__(self, args, work: Path):
        self.args, self.work = args, work
        self.fp32 = embedded_model_path(args.model) if is_model_name(args.model) else Path(args.model)
        self.c = Runtime(self.fp32, threads=1).contract
        self.n, self.h, self.w = self.c.bins_per_window, args.height, args.width
        n = self.n
        split = calibration_windows(n) * (n - 1)
        still = calibration_windows(n, STILL_BINS) * (n - 1)
        rt = Runtime(self.fp32)
        self.feeds = [f for part in (synth_bins(self.c, split + 1, self.h, self.w)[:split],
                                     still_bins(self.c, still + 1, self.h, self.w)[:still])
                      for f, _ in iter_steps(rt, part, window_resets(len(part), n))]
        self.convs = [nd.name for nd in onnx.load(str(self.fp32)).graph.node if nd.op_type == "Conv"]
        self.k = 0

    def quantize(self, nodes, percentile=PERCENTILE, quant_format=QuantFormat.QDQ) -> Path:
        self.k += 1
        out = self.work / f"v{self.k}.onnx"
        _quantize(self.fp32, out, self.feeds, ("Conv",), True, nodes=nodes, percentile=percentile,
                  quant_format=quant_format)
        proto, ref = onnx.load(str(out)), onnx.load(str(self.fp32))
        del proto.metadata_props[:]
        proto.metadata_props.extend(ref.metadata_props)
        onnx.save(proto, str(out))
        return out

    def synth(self, seed, motion, seconds):
        from evaedge.synth.recording import generate
        from evaedge.uvg import unified_voxel_grid

        rec = generate(seconds=seconds, height=self.h, width=self.w, seed=seed, motion=motion,
                       tau_us=self.c.tau_us, bins=self.n)
        ev = rec.events
        bins = unified_voxel_grid(ev.x, ev.y, ev.t_us, ev.p, t0_us=rec.config.t0_us,
                                  tau_us=self.c.tau_us, bins=len(rec.gt.t_us) + 1, height=self.h,
                                  width=self.w)
        return rec, bins

    def finals(self, path, bins):
        flows = rollout(Runtime(path, threads=2), bins, window_resets(len(bins), self.n))[1:]
        return flows[self.n - 2::self.n - 1], list(range(self.n - 2, len(bins) - 1, self.n - 1))

    def final_epe(self, path, rec, bins) -> float:
        from evaedge.evaluation.metrics import epe

        flows, idx = self.finals(path, bins)
        return float(np.mean([epe(f, rec.gt.flow[i], rec.gt.valid[i]) for f, i in zip(flows, idx)]))

    def still_flow(self, path, bins, rec=None) -> float:
        """Mean |flow| at window ends on pixels with no event within 8 px (and true flow 0)."""
        flows, idx = self.finals(path, bins)
        out = []
        for k, (f, i) in enumerate(zip(flows, idx)):
            mask = still_pixels(bins[k * (self.n - 1):k * (self.n - 1) + self.n])
            if rec is not None:
                mask &= np.abs(rec.gt.flow[i]).sum(0) == 0
            out.append(np.sqrt((f ** 2).sum(0))[mask].mean())
        return float(np.mean(out))

    def speed(self, paths: dict) -> dict:
        """fp32/variant step-time ratio: median over rounds of per-round median CPU times."""
        rts = {k: Runtime(p, threads=1) for k, p in {"fp32": self.fp32, **paths}.items()}
        bins = synth_bins(self.c, self.args.steps + 4, self.h, self.w)
        rounds = {k: [] for k in rts}
        for _ in range(self.args.rounds):
            loops = {k: iter_steps(rt, bins, window_resets(len(bins), self.n)) for k, rt in rts.items()}
            per = {k: [] for k in rts}
            for i in range(len(bins)):
                for k, loop in loops.items():
                    t0 = time.thread_time()
                    next(loop)
                    if i >= 3:
                        per[k].append(time.thread_time() - t0)
            for k in rts:
                rounds[k].append(np.median(per[k]) * 1e3)
        base = np.asarray(rounds["fp32"])
        return {k: (float(np.median(v)), float(np.median(base / np.asarray(v)))) for k, v in rounds.items()}


def section_layers(b: Bench) -> None:
    recm, bm = b.synth(1100, "mixed", 0.5)
    reco, bo = b.synth(1101, "objects", 0.5)
    groups = {nm: [nm] for nm in b.convs}
    for part in ("encoder", "upsample"):
        groups[f"[{part}]"] = [nm for nm in b.convs if f"/{part}/" in nm]
    levels = sorted({nm.split("/")[1] for nm in b.convs if nm.startswith("/levels.")})
    for lv in levels:
        for part in ("gru", "head"):
            groups[f"[{lv} {part}]"] = [nm for nm in b.convs if nm.startswith(f"/{lv}/{part}/")]
    groups["[shipped recipe]"] = int8_convs(onnx.load(str(b.fp32)))
    groups["[every conv]"] = b.convs
    ref, idx = b.finals(b.fp32, bm)
    e32, s32 = b.final_epe(b.fp32, recm, bm), b.still_flow(b.fp32, bo, reco)
    print(f"[layers] {b.fp32.name} at {b.h}x{b.w}: validation synth mixed 1100 / objects 1101 "
          f"(0.5 s each), percentile {PERCENTILE} ranges; fp32 final EPE {e32:.4f} px, still "
          f"|flow| {s32:.4f} px")
    paths, acc = {}, {}
    for name, nodes in groups.items():
        if not nodes:
            continue
        paths[name] = b.quantize(nodes)
        flows, _ = b.finals(paths[name], bm)
        diff = float(np.mean([np.sqrt(((f - r) ** 2).sum(0)).mean() for f, r in zip(flows, ref)]))
        acc[name] = (b.final_epe(paths[name], recm, bm), diff, b.still_flow(paths[name], bo, reco))
    speed = b.speed(paths)
    print(f"| int8 conv(s) | final EPE / fp32 | mean abs(flow - fp32) px | still abs(flow) px (fp32 {s32:.4f}) "
          f"| step fp32/int8 |\n|---|---:|---:|---:|---:|")
    for name, (e, d, s) in acc.items():
        print(f"| {name} | {e / e32:.3f} | {d:.4f} | {s:.4f} | {speed[name][1]:.3f} |")
    print(f"fp32 step {speed['fp32'][0]:.1f} ms (1 thread, CPU time); {cpu_line()}")


def section_recipes(b: Bench) -> None:
    gru = int8_convs(onnx.load(str(b.fp32)))
    variants = {"old: MinMax, every conv": b.quantize(b.convs, percentile=None),
                "shipped: percentile, GRU convs": b.quantize(gru),
                "GRU convs, QOperator": b.quantize(gru, quant_format=QuantFormat.QOperator),
                "every conv, percentile, QOperator": b.quantize(b.convs, quant_format=QuantFormat.QOperator)}
    secs = b.args.seconds
    recm, bm = b.synth(1000, "mixed", secs)
    reco, bo = b.synth(1004, "objects", secs)
    real = None
    if b.args.real.is_file():
        count = int(0.55e6 // b.c.tau_us) // (b.n - 1) * (b.n - 1) + 1
        real = recording_bins(b.args.real, b.c, count, b.h, b.w)
    print(f"[recipes] {b.fp32.name} at {b.h}x{b.w}; unseen synth mixed 1000 / objects 1004 "
          f"({secs:g} s each){f', real {b.args.real.name}' if real is not None else ''}; "
          f"calibration {CALIBRATION_BINS}+ moving + {STILL_BINS}+ still-camera synth bins")
    rows = {}
    for name, path in {"fp32": b.fp32, **variants}.items():
        rows[name] = (b.final_epe(path, recm, bm), b.still_flow(path, bo, reco),
                      b.still_flow(path, real) if real is not None else float("nan"))
    speed = b.speed(variants)
    e32 = rows["fp32"][0]
    print("| variant | final EPE px (ratio) | still synth abs(flow) px | still real abs(flow) px | "
          "step ms | fp32/this |\n|---|---:|---:|---:|---:|---:|")
    for name, (e, s, r) in rows.items():
        ms, ratio = speed[name]
        print(f"| {name} | {e:.4f} ({e / e32:.3f}) | {s:.4f} | {r:.4f} | {ms:.1f} | {ratio:.3f} |")
    print(f"{b.args.rounds} rounds x {b.args.steps} steps, 1 thread, CPU time; {cpu_line()}")


def section_nodes(b: Bench) -> None:
    gru = int8_convs(onnx.load(str(b.fp32)))
    paths = {"fp32": b.fp32, "shipped int8": b.quantize(gru),
             "every conv int8 (QOperator)": b.quantize(b.convs, quant_format=QuantFormat.QOperator)}
    profiles = {name: op_profile(b, path) for name, path in paths.items()}
    ops = sorted({op for per, _ in profiles.values() for op in per},
                 key=lambda op: -max(per.get(op, (0, 0))[0] for per, _ in profiles.values()))
    print(f"[nodes] {b.fp32.name} at {b.h}x{b.w}, 1 thread, onnxruntime profile over {b.args.steps} steps "
          "(wall clock inside the session): ms per step (nodes per step)")
    print("| op | " + " | ".join(profiles) + " |\n|---|" + "---:|" * len(profiles))
    print("| **step (model_run p50)** | " + " | ".join(f"**{run:.1f}**" for _, run in profiles.values()) + " |")
    for op in ops:
        cells = [f"{per[op][0]:.2f} ({per[op][1]:.0f})" if op in per else "–" for per, _ in profiles.values()]
        if max(per.get(op, (0, 0))[0] for per, _ in profiles.values()) >= 0.2:
            print(f"| {op} | " + " | ".join(cells) + " |")
    print(f"(ops under 0.2 ms per step left out); {cpu_line()}")


def op_profile(b: Bench, path: Path) -> tuple[dict, float]:
    """({op type: (ms per step, nodes per step)}, model_run p50 ms) from onnxruntime's profiler."""
    import json
    import os

    import onnxruntime as ort
    from evaedge.runtime.session import session_options

    rt = Runtime(path, threads=1)
    opts = session_options(1)
    opts.enable_profiling, opts.profile_file_prefix = True, str(b.work / f"profile_{path.stem}")
    for name, value in rt._symbolic_dims((b.h, b.w)).items():
        opts.add_free_dimension_override_by_name(name, value)
    session = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
    bins = synth_bins(b.c, b.args.steps + 5, b.h, b.w)
    outputs, state = [o.name for o in session.get_outputs()], rt.initial_state(b.h, b.w)
    for i, reset in enumerate(window_resets(len(bins), b.n)):
        out = session.run(outputs, rt.feeds(bins[i], state, reset))
        state = dict(zip(rt.state_names, out[1:]))
    trace = session.end_profiling()
    events = json.loads(Path(trace).read_text())
    os.remove(trace)
    runs = [e["dur"] for e in events if e.get("name") == "model_run"][5:]  # warm-up left out
    time_us, count = {}, {}
    for e in events:
        if e.get("cat") == "Node" and e["name"].endswith("_kernel_time"):
            op = e["args"]["op_name"]
            time_us[op] = time_us.get(op, 0) + e["dur"]
            count[op] = count.get(op, 0) + 1
    steps = len(bins)
    return {op: (t / steps / 1e3, count[op] / steps) for op, t in time_us.items()}, float(np.median(runs)) / 1e3


def main() -> None:
    args = parse_args()
    print(f"# {cpu_line()}")
    with tempfile.TemporaryDirectory(prefix="bench-int8-") as work:
        bench = Bench(args, Path(work))
        for name in args.sections.split(","):
            globals()[f"section_{name.strip()}"](bench)


if __name__ == "__main__":
    main()
