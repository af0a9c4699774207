"""Self-supervised losses against each other on synth windows with exact, time-dense ground truth.

    python benchmarks/selfsup_losses.py [--windows 24] [--size 128x160] [--seed 0]

Each loss scores the true flow and wrong ones on the same events: zero, reversed, 0.5x, 2x, a
scale grid 0.6-1.5 (where is its minimum? a loss whose minimum sits below 1 teaches a network to
under-read motion) and a collapsing flow (every event pulled towards the frame centre). Losses:
- `gradient` (ours, selfsup.contrast_loss): time-dense warp to both ends of each bin's span,
  squared gradient of the blurred image of warped events, over the zero-flow score;
- `variance`: the same warp, image variance (Gallego et al. 2018's IWE variance);
- `timestamp`: the per-pixel average-timestamp loss (Zhu et al. 2019) with Hagenaars et al.
  2021's scaling (divided by the number of pixels with events), warped to both window ends with
  the same time-dense flow, over its zero-flow value.
Windows come from domain-randomised recordings (noise, hot pixels, thresholds varied: real-like).
Lower is better for all three (ratios to zero flow: 1 = standing still).
"""

from __future__ import annotations

import argparse
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

import numpy as np  # noqa: E402
import torch  # noqa: E402

from evaedge.models.selfsup import EventBatch, contrast_loss  # noqa: E402
from evaedge.synth import generate, randomized_config  # noqa: E402

TAU, BINS = 5000, 11
SCALES = (0.6, 0.7, 0.8, 0.9, 1.0, 1.1, 1.25, 1.5)


def windows(count: int, height: int, width: int, seed: int):
    """[(x, y, t from the window start, p), flows [N,2,H,W]] from randomised recordings."""
    out, k = [], 0
    while len(out) < count:
        cfg = randomized_config(seed * 1000 + k, height=height, width=width, bins=BINS, tau_us=TAU,
                                seconds=0.1)
        rec = generate(cfg)
        k += 1
        for start in np.unique(rec.gt.window_start_us):
            frames = np.flatnonzero(rec.gt.window_start_us == start)
            frames = frames[np.argsort(rec.gt.t_us[frames])]
            flows = np.concatenate([np.zeros((1, 2, height, width), np.float32), rec.gt.flow[frames]])
            inside = np.flatnonzero((rec.events.t_us >= start) & (rec.events.t_us <= start + (BINS - 1) * TAU))
            if len(inside) < 2000 or np.abs(flows[-1]).mean() < 0.3:  # still windows rank nothing
                continue
            ev = rec.events[inside]
            out.append(((ev.x.astype(np.int64), ev.y.astype(np.int64), ev.t_us - start,
                         ev.p.astype(np.int64)), flows))
    return out[:count]


def displacement_at_events(flows: np.ndarray, x, y, t) -> np.ndarray:
    """[2, E]: the time-dense flow's displacement t0 -> t of each event, read at its pixel."""
    n = flows.shape[0]
    pos = t / TAU
    seg = np.clip(np.ceil(pos).astype(int), 1, n - 1)
    frac = np.clip(pos - (seg - 1), 0, 1)
    lo, hi = flows[seg - 1, :, y, x], flows[seg, :, y, x]  # [E, 2]
    return (lo + frac[:, None] * (hi - lo)).T


def timestamp_score(flows: np.ndarray, events, height: int, width: int) -> float:
    """Average-timestamp loss of both references (t0 and t1), per polarity, over zero flow's."""
    x, y, t, p = events
    window = (BINS - 1) * TAU
    d = displacement_at_events(flows, x, y, t)
    x0, y0 = x - d[0], y - d[1]
    x1, y1 = x0 + flows[-1, 0, y, x], y0 + flows[-1, 1, y, x]
    a = t / window

    def loss(xw, yw, weight_time):
        total = 0.0
        for pol in (0, 1):
            m = p == pol
            xi, yi = np.rint(xw[m]).astype(int), np.rint(yw[m]).astype(int)
            ok = (xi >= 0) & (xi < width) & (yi >= 0) & (yi < height)
            pix = yi[ok] * width + xi[ok]
            counts = np.bincount(pix, minlength=height * width)
            stamps = np.bincount(pix, weight_time[m][ok], minlength=height * width)
            mean = stamps / np.maximum(counts, 1)
            total += (mean ** 2).sum() / max(np.count_nonzero(counts), 1)
        return total

    warped = loss(x0, y0, a) + loss(x1, y1, 1 - a)
    still = loss(x.astype(float), y.astype(float), a) + loss(x.astype(float), y.astype(float), 1 - a)
    return warped / still


def torch_score(measure: str):
    def score(flows: np.ndarray, events, height: int, width: int) -> float:
        batch = EventBatch.from_lists([events], TAU)
        f = torch.from_numpy(flows.astype(np.float32))[None]
        return float(np.mean([float(contrast_loss(f, batch, measure=measure)) for _ in range(3)]))
    return score


LOSSES = {"gradient": torch_score("gradient"), "variance": torch_score("variance"),
          "timestamp": timestamp_score}


def collapsing(height: int, width: int) -> np.ndarray:
    """Time-dense flows that pull every event towards the centre by the window's end."""
    ys, xs = np.mgrid[0:height, 0:width]
    final = np.stack([xs - width / 2, ys - height / 2]).astype(np.float32)
    return np.stack([final * j / (BINS - 1) for j in range(BINS)])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--windows", type=int, default=24)
    ap.add_argument("--size", default="128x160")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    torch.manual_seed(args.seed)
    torch.set_num_threads(1)
    h, w = (int(v) for v in args.size.split("x"))
    data = windows(args.windows, h, w, args.seed)
    print(f"{len(data)} windows {h}x{w}, mean |final flow| "
          f"{np.mean([np.hypot(*f[-1]).mean() for _, f in data]):.2f} px")
    print("\n| loss | true < zero | true < reversed | true < 0.5x | true < 2x | true < collapse "
          "| scale of the minimum (median, mean) | score: true / 0.5x / 2x / collapse |")
    print("|---|---|---|---|---|---|---|---|")
    for name, score in LOSSES.items():
        rows = []
        for events, flows in data:
            grid = [score(flows * s, events, h, w) for s in SCALES]
            rows.append({"true": score(flows, events, h, w), "zero": score(flows * 0, events, h, w),
                         "rev": score(-flows, events, h, w), "half": score(flows * 0.5, events, h, w),
                         "double": score(flows * 2, events, h, w),
                         "collapse": score(collapsing(h, w), events, h, w),
                         "argmin": SCALES[int(np.argmin(grid))]})
        share = {k: np.mean([r["true"] < r[k] for r in rows]) for k in ("zero", "rev", "half", "double", "collapse")}
        arg = np.array([r["argmin"] for r in rows])
        mean = {k: np.mean([r[k] for r in rows]) for k in ("true", "half", "double", "collapse")}
        print(f"| {name} | {share['zero']:.0%} | {share['rev']:.0%} | {share['half']:.0%} | "
              f"{share['double']:.0%} | {share['collapse']:.0%} | {np.median(arg):.2f}, {arg.mean():.2f} | "
              f"{mean['true']:.3f} / {mean['half']:.3f} / {mean['double']:.3f} / {mean['collapse']:.3f} |",
              flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
