"""Export-side measurements behind the choices in evaedge/export (needs the export extra).

Sections (pick with --sections; all by default):
  export    export time: TorchScript (dynamo=False) vs dynamo (external_data=False), fixed size
  simplify  node count and step latency: raw vs onnxsim vs onnxslim (fixed and dynamic graphs)
  dynamic   step latency of a --dynamic export against a fixed-size export at the same size
  int8      int8 (QDQ, QUInt8 activations / QInt8 weights) vs fp32: speed ratio and flow error,
            convs only vs every op onnxruntime quantizes; calibrated on synth UVG bins
  int8gt    fp32 and int8 final-bin EPE against ground truth on an unseen synth recording
  warp      the feature warp as one GridSample node vs the gather form, whole-step latency
  full      `export_step_graph` end to end (dsec at 480x640: the 60 s budget)

Latency protocol: warm-up steps, then a real rollout (evolving states, resets at
window starts); variants interleaved step by step because the machine is shared; min, p50 and p90
reported (the minimum is the least disturbed by other load; ratios are given for p50 and min).

    nice -n 10 python benchmarks/bench_export.py --preset small --sections simplify,dynamic,int8,warp
    nice -n 10 python benchmarks/bench_export.py --preset small --clock cpu   # on a busy machine
    nice -n 10 python benchmarks/bench_export.py --ckpt models/evaflow-small-synth.pt --sections int8,int8gt
    nice -n 10 python benchmarks/bench_export.py --preset dsec --height 480 --width 640 --sections full
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import torch

from evaedge.export import export_model, export_step_graph
from evaedge.export.metadata import build_contract, write_metadata
from evaedge.export.onnx_export import export_onnx
from evaedge.export.parity import check_parity, iter_steps, rollout, window_resets
from evaedge.runtime import Runtime
from evaedge.export.simplify import node_count, simplify
from evaedge.export.timing import step_latency_ms
from evaedge.export.wrapper import StepGraph
from evaedge.onnx.macs import count_graph_macs


def parse_args():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--preset", default="small", help="random-weight preset (ignored with --ckpt)")
    ap.add_argument("--ckpt", type=Path, help="a trained checkpoint instead of a random preset")
    ap.add_argument("--weight-noise", type=float, default=0.01,
                    help="random presets: weight noise (a fresh model's flow is exactly 0)")
    ap.add_argument("--height", type=int, help="graph size (default: training size, padded to /32)")
    ap.add_argument("--width", type=int)
    ap.add_argument("--threads", type=int, default=2, help="intra-op threads (--clock cpu: 1)")
    ap.add_argument("--clock", choices=("wall", "cpu"), default="wall",
                    help="cpu: 1-thread CPU time per step, robust to other load on the machine")
    ap.add_argument("--steps", type=int, default=40, help="timed steps per variant")
    ap.add_argument("--warmup", type=int, default=10)
    ap.add_argument("--sections", default="export,simplify,dynamic,int8,warp")
    ap.add_argument("--gt-seconds", type=float, default=1.0, help="int8gt: synth recording length")
    return ap.parse_args()


def load_model(args, warp: str | None = None):
    from evaedge.models import EvaFlow, get_preset, load_checkpoint

    if args.ckpt:
        model = load_checkpoint(args.ckpt)
        if warp:
            for level in model.levels:
                level.warp.mode = warp
        return model.eval()
    torch.manual_seed(0)
    config = get_preset(args.preset)
    model = EvaFlow(config.replace(warp=warp) if warp else config).eval()
    with torch.no_grad():  # a fresh model's FlowHeads are zero: nudge them so flows are not 0
        for param in model.parameters():
            param.add_(torch.randn_like(param) * args.weight_noise)
    return model


def size_of(args, model) -> tuple[int, int]:
    cfg = model.config
    pad = lambda s: -(-s // 32) * 32  # noqa: E731
    return args.height or pad(cfg.height), args.width or pad(cfg.width)


def save_graph(model, proto, path, height, width, dynamic) -> Path:
    """Write `proto` with the contract metadata, so the parity/timing helpers can read it."""
    contract = build_contract(model, height=height, width=width, dynamic=dynamic, precision="fp32",
                              macs_per_step=count_graph_macs(proto, height, width).conv_macs)
    write_metadata(proto, contract)
    onnx.save(proto, str(path))
    return Path(path)


def latency(paths: dict[str, Path], args, height, width) -> dict[str, np.ndarray]:
    runtimes = {name: Runtime(p, args.threads) for name, p in paths.items()}
    contract = next(iter(runtimes.values())).contract
    return step_latency_ms(runtimes, contract, height, width, warmup=args.warmup, steps=args.steps,
                           clock=args.clock)


def show(label: str, times: np.ndarray, base: np.ndarray | None = None) -> None:
    """p50/p90 and the minimum: on a shared machine the minimum is the least disturbed figure."""
    p50, p90 = np.percentile(times, [50, 90])
    ratio = (f"  speed-up vs first: p50 x{np.median(base) / p50:.2f}, min x{base.min() / times.min():.2f}"
             if base is not None else "")
    print(f"  {label:<14s} min {times.min():7.2f}  p50 {p50:7.2f}  p90 {p90:7.2f} ms{ratio}")


def section_export(args, work):
    model = load_model(args)
    h, w = size_of(args, model)
    print(f"[export] {model.config.name} at {h}x{w}, fixed size, opset 18 (dynamo needs >= 18)")
    for exporter in ("torchscript", "dynamo", "torchscript"):
        t0 = time.perf_counter()
        try:
            proto = export_onnx(StepGraph(model), h, w, opset=18, exporter=exporter)
        except ImportError as exc:  # dynamo needs onnxscript, not a dependency of evaedge
            print(f"  {exporter:<12s} skipped: {exc}")
            continue
        print(f"  {exporter:<12s} {time.perf_counter() - t0:6.2f} s, {node_count(proto)} nodes, "
              f"{len(proto.SerializeToString()) / 1e6:.2f} MB in one file")


def section_simplify(args, work):
    model = load_model(args)
    h, w = size_of(args, model)
    for dynamic in (False, True):
        print(f"[simplify] {model.config.name} at {h}x{w}, {'dynamic' if dynamic else 'fixed'}")
        raw = export_onnx(StepGraph(model), h, w, dynamic=dynamic)
        paths = {}
        for backend in ("none", "onnxsim", "onnxslim"):
            t0 = time.perf_counter()
            proto = simplify(onnx.ModelProto.FromString(raw.SerializeToString()), backend)
            took = time.perf_counter() - t0
            paths[backend] = save_graph(model, proto, work / f"{backend}{dynamic}.onnx", h, w, dynamic)
            parity = check_parity(model, paths[backend], h, w).max_abs_px
            print(f"  {backend:<9s} {node_count(proto):5d} nodes ({took:5.2f} s), parity {parity:.1e} px")
        times = latency(paths, args, h, w)
        for name, t in times.items():
            show(name, t, times["none"])


def section_dynamic(args, work):
    model = load_model(args)
    h, w = size_of(args, model)
    print(f"[dynamic] {model.config.name}: --dynamic vs fixed export, both run at {h}x{w}")
    paths = {}
    for dynamic in (False, True):
        report = export_model(model, work / f"dyn{dynamic}.onnx", height=h, width=w, dynamic=dynamic)
        paths["dynamic" if dynamic else "fixed"] = report.path
        print(f"  {'dynamic' if dynamic else 'fixed':<8s} {report.nodes_after} nodes, "
              f"parity {report.max_parity_px:.1e} px")
    times = latency(paths, args, h, w)
    for name, t in times.items():
        show(name, t, times["fixed"])


def section_int8(args, work):
    from evaedge.export.calibration import synth_bins
    from evaedge.export.quantize import _quantize, calibration_windows

    model = load_model(args)
    h, w = size_of(args, model)
    fp32 = export_model(model, work / "fp32.onnx", height=h, width=w).path
    s32 = Runtime(fp32, args.threads)
    contract = s32.contract
    n = contract.bins_per_window
    split = calibration_windows(n) * (n - 1)
    bins = synth_bins(contract, split + 2 * (n - 1) + 1, h, w)
    feeds = [f for f, _ in iter_steps(s32, bins[:split], window_resets(split, n))]
    ev, resets = bins[split:], window_resets(len(bins) - split, n)
    ref = rollout(s32, ev, resets)[1:]
    print(f"[int8] {model.config.name} at {h}x{w}: calibrated on {split} synth bins, error on the next "
          f"2 windows ({len(ev) - 1} bins); fp32 mean |flow| {np.sqrt((ref ** 2).sum(1)).mean():.3f} px")
    convq = [nd.name for nd in onnx.load(str(fp32)).graph.node if "gru/convq" in nd.name]
    paths = {"fp32": fp32}
    for name, ops, exclude in (("int8 conv", ("Conv",), ()), ("int8 conv+relu", ("Conv", "Relu"), ()),
                               ("int8 conv,q32", ("Conv",), convq), ("int8 all ops", None, ())):
        path = work / f"{name.replace(' ', '_').replace(',', '_')}.onnx"
        _quantize(fp32, path, feeds, ops, True, exclude)
        paths[name] = path
        ours = rollout(Runtime(path, args.threads), ev, resets)[1:]
        epe = np.sqrt(((ours - ref) ** 2).sum(1)).mean((1, 2))
        print(f"  {name:<14s} EPE vs fp32: mean {epe.mean():.4f} px, window-final bins "
              f"{epe[n - 2::n - 1].mean():.4f} px")
    print("  (conv,q32: the ConvGRU candidate convs left in fp32)")
    times = latency(paths, args, h, w)
    for name, t in times.items():
        show(name, t, times["fp32"])


def section_int8gt(args, work):
    """Against ground truth on an unseen synth recording: final-bin EPE of fp32 and int8."""
    from evaedge.synth.recording import generate
    from evaedge.export.parity import iter_steps
    from evaedge.export.quantize import OP_TYPES
    from evaedge.evaluation.metrics import epe
    from evaedge.uvg import unified_voxel_grid

    model = load_model(args)
    h, w = size_of(args, model)
    n, tau = model.config.bins, model.config.tau_us
    rh, rw = model.config.height, model.config.width  # recording at the training size, padded
    paths = {}
    for name, precision in (("fp32", "fp32"), ("int8", "int8")):
        paths[name] = export_model(model, work / f"gt_{name}.onnx", height=h, width=w,
                                   precision=precision).path
    rec = generate(seconds=args.gt_seconds, height=rh, width=rw, seed=4242, motion="mixed",
                   tau_us=tau, bins=n)
    count = len(rec.gt.t_us) + 1
    assert np.array_equal(rec.gt.t_us, rec.config.t0_us + tau * np.arange(1, count))  # frame i = bin i+1
    bins = np.zeros((count, h, w), np.float32)
    ev = rec.events
    bins[:, :rh, :rw] = unified_voxel_grid(ev.x, ev.y, ev.t_us, ev.p, t0_us=rec.config.t0_us,
                                           tau_us=tau, bins=count, height=rh, width=rw)
    resets = window_resets(count, n)
    last = np.flatnonzero((np.arange(1, count) % (n - 1)) == 0)  # frames ending a window
    print(f"[int8gt] {model.config.name} {h}x{w} on unseen synth mixed ({args.gt_seconds} s, "
          f"{len(last)} windows, seed 4242), int8 ops {OP_TYPES}")
    zero = np.mean([epe(np.zeros_like(rec.gt.flow[i]), rec.gt.flow[i], rec.gt.valid[i]) for i in last])
    print(f"  zero flow       final-bin EPE {zero:.4f} px")
    for name, path in paths.items():
        flows = [f for _, f in iter_steps(Runtime(path, args.threads), bins, resets)][1:]
        errs = [epe(flows[i][:, :rh, :rw], rec.gt.flow[i], rec.gt.valid[i]) for i in range(len(flows))]
        print(f"  {name:<14s}  final-bin EPE {np.mean([errs[i] for i in last]):.4f} px, "
              f"all bins {np.mean(errs):.4f} px")


def section_warp(args, work):
    paths, h, w = {}, None, None
    for warp in ("grid_sample", "gather"):
        model = load_model(args, warp)
        h, w = size_of(args, model)
        paths[warp] = export_model(model, work / f"{warp}.onnx", height=h, width=w).path
    print(f"[warp] {model.config.name} at {h}x{w}: GridSample node vs gather form (same numbers)")
    times = latency(paths, args, h, w)
    for name, t in times.items():
        show(name, t, times["grid_sample"])


def section_full(args, work):
    from evaedge.models import save_checkpoint

    model = load_model(args)
    ckpt = args.ckpt
    if ckpt is None:
        ckpt = work / "m.pt"
        save_checkpoint(ckpt, model)
    h, w = size_of(args, model)
    for dynamic in (False, True):
        t0, cpu0 = time.perf_counter(), time.process_time()
        r = export_step_graph(ckpt, work / f"full{dynamic}.onnx", height=h, width=w, dynamic=dynamic)
        print(f"[full] {model.config.name} {h}x{w} {'dynamic' if dynamic else 'fixed'}: "
              f"{time.perf_counter() - t0:.1f} s wall, {time.process_time() - cpu0:.1f} s CPU "
              f"(trace {r.export_s:.1f} s, simplify {r.simplify_s:.1f} s, parity {r.parity_s:.1f} s), "
              f"{r.nodes_before} -> {r.nodes_after} nodes, "
              f"parity {r.max_parity_px:.1e} px, {r.macs.summary()}, PyTorch {r.torch_macs:,} MACs")


def main():
    args = parse_args()
    if args.clock == "cpu":
        args.threads = 1
    torch.set_num_threads(args.threads)
    print(f"# torch {torch.__version__}, onnx {onnx.__version__}, onnxruntime {ort.__version__}, "
          f"{platform.processor() or platform.machine()}, {args.threads} threads, {args.steps} steps, "
          f"{args.clock} clock, load average {os.getloadavg()[0]:.1f}")
    with tempfile.TemporaryDirectory() as work:
        for name in args.sections.split(","):
            globals()[f"section_{name.strip()}"](args, Path(work))


if __name__ == "__main__":
    main()
