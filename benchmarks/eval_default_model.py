"""Accuracy of a checkpoint on unseen synth recordings, with PyTorch (the reference figures).

For each recording (made here if absent, seeds never used in training) and each window:
final-bin EPE against the zero-flow EPE, 1PE/3PE; intermediate-bin EPE against linear
interpolation of the final flow (j/(N−1)·F, with the predicted and with the true final flow);
RFWL of the predicted and the true final flow over the window's events.

    python benchmarks/eval_default_model.py models/evaflow-small-synth.pt [--work out/eval] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np
import torch

from evaedge.events import open_events
from evaedge.synth.recording import synthesize
from evaedge.evaluation.metrics import npe, rfwl
from evaedge.models import load_checkpoint
from evaedge.models.data import index_windows
from evaedge.models.supervised import pad_to_multiple

# (name, motion, seed, seconds, other synth options): seeds disjoint from scripts/train_default.sh.
# The still-camera sets: objects at the default speed, and slow ones (25 px/s, ~1 px per 50 ms
# window, like the person in the real sample.aedat4) with hot pixels and more noise.
EVAL_SETS = [("mixed_1000", "mixed", 1000, 2.0, {}), ("curved_1001", "curved", 1001, 2.0, {}),
             ("linear_1002", "linear", 1002, 1.0, {}), ("rotation_1003", "rotation", 1003, 1.0, {}),
             ("objects_1004", "objects", 1004, 2.0, {}),
             ("objects_slow_1005", "objects", 1005, 2.0,
              dict(speed_px_s=25.0, spin=0.25, noise_rate_hz=1.0, hot_pixel_fraction=2e-4)),
             # camera shake (issue 12): motion that turns inside a window, where intermediate flows
             # must beat interpolating the final flow
             ("shake_1006", "shake", 1006, 2.0, {}),
             # handheld and vehicle speeds (5-20 px per window, as on the real samples)
             ("fast_1007", "mixed", 1007, 2.0, dict(speed_px_s=500.0, texture="photo-val"))]


def make_recording(work, name, motion, seed, seconds, meta, options):
    path = os.path.join(work, name)
    if not os.path.exists(os.path.join(path, "flow_gt.h5")):
        synthesize(path, seconds=seconds, motion=motion, seed=seed, height=meta["height"],
                   width=meta["width"], tau_us=meta["tau_us"], bins=meta["bins"], **options)
    return path


def _epe_map(a, b):
    return np.linalg.norm(a - b, axis=0)


def evaluate_recording(model, path, meta) -> dict:
    n, tau = meta["bins"], meta["tau_us"]
    data = index_windows([path], bins=n, tau_us=tau, dense=True)
    h, w = data.size
    sums = {k: 0.0 for k in ("final", "zero", "inter", "interp_pred", "interp_gt", "rfwl_pred",
                             "rfwl_gt")}
    counts = {"final": 0, "inter": 0, "rfwl": 0}
    per_bin = np.zeros(n)
    per_bin_count = np.zeros(n)
    one_pe, three_pe = [], []
    with open_events(os.path.join(path, "events.h5")) as src:
        for k in range(len(data)):
            window_bins, gt, valid = data.read(k)  # gt [N-1,2,H,W] for bins 1..N-1
            bins = torch.from_numpy(window_bins[None])
            with torch.no_grad():
                pred = model(pad_to_multiple(bins))[0, :, :, :h, :w].numpy()
            final_pred, final_gt, v = pred[-1], gt[-1], valid[-1]
            sums["final"] += _epe_map(final_pred, final_gt)[v].sum()
            sums["zero"] += np.linalg.norm(final_gt, axis=0)[v].sum()
            counts["final"] += int(v.sum())
            one_pe.append(npe(final_pred, final_gt, v, 1))
            three_pe.append(npe(final_pred, final_gt, v, 3))
            for j in range(1, n):
                e = _epe_map(pred[j], gt[j - 1])[valid[j - 1]]
                per_bin[j] += e.sum()
                per_bin_count[j] += e.size
                if j < n - 1:
                    vj = valid[j - 1]
                    sums["inter"] += e.sum()
                    sums["interp_pred"] += _epe_map(j / (n - 1) * final_pred, gt[j - 1])[vj].sum()
                    sums["interp_gt"] += _epe_map(j / (n - 1) * final_gt, gt[j - 1])[vj].sum()
                    counts["inter"] += int(vj.sum())
            t0 = int(data.name(k).rsplit("@", 1)[1])
            t1 = t0 + (n - 1) * tau
            ev = src.read(t0, t1 + 1)
            if len(ev):
                kw = dict(t0_us=t0, t1_us=t1, height=h, width=w)
                sums["rfwl_pred"] += rfwl(ev.x, ev.y, ev.t_us, ev.p, final_pred, **kw)
                sums["rfwl_gt"] += rfwl(ev.x, ev.y, ev.t_us, ev.p, final_gt, **kw)
                counts["rfwl"] += 1
    f, i = max(counts["final"], 1), max(counts["inter"], 1)
    r = max(counts["rfwl"], 1)
    return {"windows": len(data), "final_epe": sums["final"] / f, "zero_epe": sums["zero"] / f,
            "final_ratio": sums["final"] / max(sums["zero"], 1e-9),
            "final_1pe": float(np.mean(one_pe)), "final_3pe": float(np.mean(three_pe)),
            "inter_epe": sums["inter"] / i, "inter_interp_pred_epe": sums["interp_pred"] / i,
            "inter_interp_gt_epe": sums["interp_gt"] / i,
            "rfwl_pred": sums["rfwl_pred"] / r, "rfwl_gt": sums["rfwl_gt"] / r,
            "per_bin_epe": [round(float(per_bin[j] / max(per_bin_count[j], 1)), 4)
                            for j in range(1, n)]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint")
    parser.add_argument("--work", default="out/eval", help="where the eval recordings are kept")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--json", action="store_true", help="print JSON only")
    parser.add_argument("--sets", nargs="+", choices=[e[0] for e in EVAL_SETS],
                        help="only these recordings (default: all)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    model = load_checkpoint(args.checkpoint)
    meta = model.meta
    results, t0 = {}, time.perf_counter()
    for name, motion, seed, seconds, options in EVAL_SETS:
        if args.sets and name not in args.sets:
            continue
        path = make_recording(args.work, name, motion, seed, seconds, meta, options)
        results[name] = evaluate_recording(model, path, meta)
    report = {"checkpoint": args.checkpoint, "preset": meta.get("preset"), "bins": meta["bins"],
              "tau_us": meta["tau_us"], "size": f"{meta['height']}x{meta['width']}",
              "torch": torch.__version__, "seconds": round(time.perf_counter() - t0, 1),
              "results": results}
    if args.json:
        print(json.dumps(report, indent=2))
        return
    print(f"{args.checkpoint}: preset {meta.get('preset')}, {meta['bins']} bins, τ {meta['tau_us']} µs, "
          f"{meta['height']}x{meta['width']}")
    print("| recording | windows | final EPE | zero-flow EPE | ratio | 1PE % | 3PE % | "
          "intermediate EPE | interp. of pred. final | interp. of true final | inter. / interp. pred. | "
          "RFWL pred | RFWL GT |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for name, r in results.items():
        print(f"| {name} | {r['windows']} | {r['final_epe']:.3f} | {r['zero_epe']:.3f} | "
              f"{r['final_ratio']:.2f} | {r['final_1pe']:.1f} | {r['final_3pe']:.1f} | "
              f"{r['inter_epe']:.3f} | {r['inter_interp_pred_epe']:.3f} | "
              f"{r['inter_interp_gt_epe']:.3f} | {r['inter_epe'] / max(r['inter_interp_pred_epe'], 1e-9):.2f} | "
              f"{r['rfwl_pred']:.3f} | {r['rfwl_gt']:.3f} |")
    for name, r in results.items():
        print(f"{name} per-bin EPE (bins 1..N-1): {r['per_bin_epe']}")


if __name__ == "__main__":
    main()
