"""`evaedge demo`: a short synthetic recording through the model, scored and pictured (no torch).

synth (events.h5 + flow_gt.h5) -> run_recording (flows.h5) -> EPE per bin, RFWL, latency, GMAC
-> flow PNGs and one side-by-side picture (events | predicted flow | ground truth | colour key).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from evaedge.events import open_events
from evaedge.synth.recording import synthesize
from evaedge.io.flowio import read_flow_file
from evaedge.io.flowvideo import png_name
from evaedge.io.viz import events_image, flow_to_color, side_by_side, wheel_image, write_png
from evaedge.evaluation.metrics import epe, evaluate_files, rfwl
from evaedge.runtime.outputs import flows_output
from evaedge.runtime.pipeline import run_recording
from evaedge.runtime.profile import StageTimer, percentiles_ms
from evaedge.runtime.session import Runtime


@dataclass
class DemoResult:
    out_dir: Path
    frames: int
    epe_final: float
    epe_intermediate: float
    epe_zero_final: float  # zero flow on the same frames: the bar a model has to clear
    rfwl_final: float
    latency_ms: dict
    inference_ms: dict
    gmacs_per_step: float
    wall_s: float
    pngs: list[str] = field(default_factory=list)
    per_bin_epe: dict = field(default_factory=dict)


def run_demo(runtime: Runtime, out_dir, *, seconds: float = 0.4, height: int = 240,
             width: int = 320, seed: int = 7, motion: str = "mixed", pictures: int = 3,
             log=lambda _: None) -> DemoResult:
    out = Path(out_dir)
    c = runtime.contract
    if not c.dynamic:
        height, width = c.height, c.width
    log(f"synthesizing {seconds:g} s of {motion} motion at {width}x{height} ...")
    synth = synthesize(out / "recording", seconds=seconds, height=height, width=width, seed=seed,
                       motion=motion, tau_us=c.tau_us, bins=c.bins_per_window)
    log(f"  {synth.num_events} events, {synth.num_frames} ground-truth frames")
    timer = StageTimer()
    flows_path = out / "flows.h5"
    with open_events(synth.events_path) as source:
        log(f"running {Path(runtime.path).name} bin by bin ...")
        flows = flows_output(flows_path, runtime, source, timer=timer)
        result = run_recording(runtime, source, [flows], timer=timer)
    scores = _scores(flows_path, synth.flow_path, c.bins_per_window)
    epe_final, epe_intermediate, epe_zero_final = scores["epe"]
    demo = DemoResult(out_dir=out, frames=result.frames, epe_final=epe_final,
                      epe_intermediate=epe_intermediate, epe_zero_final=epe_zero_final,
                      rfwl_final=_mean_rfwl(synth.events_path, flows_path, c),
                      latency_ms=percentiles_ms(result.latencies_s),
                      inference_ms=timer.summary("inference"),
                      gmacs_per_step=c.macs_at(*result.model_input) / 1e9, wall_s=result.wall_s,
                      per_bin_epe=scores["per_bin"])
    demo.pngs = _pictures(out, synth.events_path, flows_path, synth.flow_path, pictures, c)
    return demo


def _scores(flows_path, gt_path, bins: int) -> dict:
    report = evaluate_files(flows_path, gt_path)
    per_bin = {int(b): m for b, m in report["per_bin"].items()}
    final = per_bin[bins - 1]["EPE"]
    mid = [m for b, m in per_bin.items() if b < bins - 1]
    weights = np.array([m["pixels"] for m in mid], np.float64)
    intermediate = float(np.average([m["EPE"] for m in mid], weights=weights)) if mid else float("nan")
    return {"epe": (final, intermediate, _zero_flow_epe(gt_path, bins)),
            "per_bin": {b: m["EPE"] for b, m in per_bin.items()}}


def _zero_flow_epe(gt_path, bins: int) -> float:
    gt = read_flow_file(gt_path)
    final = np.flatnonzero(gt.bin_index == bins - 1)
    return float(np.mean([epe(np.zeros_like(gt.flow[k]), gt.flow[k], gt.valid[k]) for k in final]))


def _mean_rfwl(events_path, flows_path, contract) -> float:
    """RFWL of each window's final flow over that window's events (> 1: sharper than no flow)."""
    pred = read_flow_file(flows_path)
    final = np.flatnonzero(pred.bin_index == contract.bins_per_window - 1)
    values = []
    with open_events(events_path) as source:
        for k in final:
            t0, t1 = int(pred.window_start_us[k]), int(pred.t_us[k])
            ev = source.read(t0, t1 + 1)
            values.append(rfwl(ev.x, ev.y, ev.t_us, ev.p, pred.flow[k], t0_us=t0, t1_us=t1,
                               height=source.height, width=source.width))
    return float(np.nanmean(values)) if values else float("nan")


def _pictures(out: Path, events_path, flows_path, gt_path, count: int, contract) -> list[str]:
    pred, gt = read_flow_file(flows_path), read_flow_file(gt_path)
    gt_index = {(int(t), int(w)): k for k, (t, w) in enumerate(zip(gt.t_us, gt.window_start_us))}
    final = np.flatnonzero(pred.bin_index == contract.bins_per_window - 1)[:count]
    paths = []
    with open_events(events_path) as source:
        for n, k in enumerate(final):
            t0, t1 = int(pred.window_start_us[k]), int(pred.t_us[k])
            g = gt.flow[gt_index[(t1, t0)]]
            scale = float(np.nanmax(np.hypot(g[0], g[1]))) or 1.0  # one scale for both flows
            path = os.fspath(out / png_name(n, t1))
            write_png(path, flow_to_color(pred.flow[k], max_flow=scale))
            paths.append(path)
            if n == 0:
                ev = source.read(t0, t1 + 1)
                panels = [events_image(ev.x, ev.y, ev.p, source.height, source.width),
                          flow_to_color(pred.flow[k], max_flow=scale), flow_to_color(g, max_flow=scale),
                          wheel_image(min(source.height, 96))]
                side = os.fspath(out / "side_by_side.png")
                write_png(side, side_by_side(panels))
                paths.insert(0, side)
    return paths
