"""Real recordings, scored on their own events: models beside the best global shift and zero flow.

    python benchmarks/real_time_dense.py CKPT [CKPT ...] [--split 0.62] [--per-bin] [--threads 1]
        [--extra out/real-extra]

For each file of ../shared/data/real/ and each part of its time split (train: the first --split of
the recording; held-out: the rest; the two ~0.1 s samples whole), every 50 ms window (the
checkpoint's bins and τ, chained from the first event) is run through each model (torch, full
sensor padded to /32) and scored with nearest-vote RFWL (docs/rfwl.md) of its final flow, beside:
- the best global integer shift (every |d| <= 10 px scored) and zero flow (1 by definition);
- the collapse figure: share of warped events on the busiest 1 % of pixels (evaluation/motion.py),
  for the model, the shift and zero flow: a higher RFWL with a far higher share is collapse;
- magnitude: mean |flow| at the events, and on windows that one shift explains (the shift's RFWL
  within 5 % of the model's and at least 1.05) the model's |flow| over the quarter-pixel-refined
  shift's |d|; since a window whose edges run mostly one way fixes the shift only across them (the
  aperture problem: its length along them is chance), also the ratio along the direction the
  events determine (evaluation/motion.peak_shape), and the full ratio on round peaks only;
- still windows (no shift beats zero flow): the model's RFWL there (1.0 is right).
--per-bin adds the time-dense rows (RFWL of F(t0 -> t_j) on the events in [t0, t_j]).
--extra DIR adds every recording in DIR, split the same way (scripts/fetch_real_extra.py fetches four).
--time-scale S plays each recording with t -> t0 + S·(t − t0) first: the same scene seen by a camera
moving 1/S times as fast (S = 0.5: twice as fast), a check of speeds the samples do not hold.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

import numpy as np  # noqa: E402
import torch  # noqa: E402

from evaedge.errors import EvaedgeError  # noqa: E402
from evaedge.evaluation.events_report import WindowScorer, best_of  # noqa: E402
from evaedge.evaluation.metrics import rfwl  # noqa: E402
from evaedge.evaluation.motion import (collapse_share, flow_along, flow_magnitude_at_events,  # noqa: E402
                                       peak_shape, refine_shift)
from evaedge.events import open_events  # noqa: E402
from evaedge.models import load_checkpoint  # noqa: E402
from evaedge.models.realdata import RealWindow, load_real_windows, window_of  # noqa: E402

REAL = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "shared", "data", "real")
FILES = ["ros2-davis346-mcap", "dvxplorer-aedat4-tonic/sample.aedat4", "ros2-evt3-db3",
         "prophesee-gen3-evt2-faery/evt2.raw", "ncars-atis-dat-tonic/sample_ncars.dat"]
# ~0.1 s samples: their last 38 % is shorter than a window, so they are held out whole
WHOLE = ["prophesee-gen3-evt2-faery/evt2.raw", "ncars-atis-dat-tonic/sample_ncars.dat"]
EXPLAINED = 0.95  # a shift "explains" a window when its RFWL is within 5 % of the model's ...
MOVING = 1.05  # ... and finds motion (on noise a shift scoring ~1.0 points anywhere)
ROUND = 0.5  # a peak whose flattest curvature is at least half its steepest fixes the shift in 2-D


def span_of(path: str) -> tuple[int, int]:
    with open_events(path) as src:
        return src.t_start_us, src.t_end_us


@torch.no_grad()
def model_flows(model, win) -> np.ndarray:
    """[N, 2, H, W] flows of one window (full sensor, zero-padded to /32)."""
    n, h, w = win.bins.shape
    bins = torch.from_numpy(win.bins.astype(np.float32))[None]
    return model(torch.nn.functional.pad(bins, (0, -w % 32, 0, -h % 32)))[0, :, :, :h, :w].numpy()


def reference(win, tau_us: int) -> dict:
    """The shift and zero-flow figures of one window (model-free, computed once)."""
    n, h, w = win.bins.shape
    kw = dict(t0_us=0, t1_us=(n - 1) * tau_us, height=h, width=w)
    t = win.t_us.astype(np.int64)
    scores = WindowScorer(win.x, win.y, t, vote="nearest", **kw).shift_scores(radius=10)
    score, shift = best_of(scores)
    shape = peak_shape(scores, shift)
    shift_flow = np.zeros((2, h, w), np.float32)
    shift_flow[0], shift_flow[1] = shift
    fine = refine_shift(win.x, win.y, t, win.p, shift, **kw)[1] if shift != (0, 0) else (0.0, 0.0)
    return {"shift": score, "shift_px": float(np.hypot(*shift)), "fine_px": float(np.hypot(*fine)),
            "strong": shape.strong, "round": shape.conditioning >= ROUND,
            "fine_along": float(np.dot(fine, shape.strong)),
            "shift_collapse": collapse_share(win.x, win.y, t, win.p, shift_flow, **kw),
            "zero_collapse": collapse_share(win.x, win.y, t, win.p, np.zeros_like(shift_flow), **kw)}


def score_model(model, win, ref: dict, tau_us: int, per_bin: bool) -> dict:
    flows = model_flows(model, win)
    n, h, w = win.bins.shape
    t = win.t_us.astype(np.int64)
    kw = dict(t0_us=0, height=h, width=w)
    final = rfwl(win.x, win.y, t, win.p, flows[-1], t1_us=(n - 1) * tau_us, vote="nearest", **kw)
    row = {"final": final, "mag": flow_magnitude_at_events(win.x, win.y, flows[-1]),
           "along": flow_along(win.x, win.y, flows[-1], ref["strong"]),
           "collapse": collapse_share(win.x, win.y, t, win.p, flows[-1], t1_us=(n - 1) * tau_us, **kw)}
    if per_bin:
        row["per_bin"] = [rfwl(win.x, win.y, t, win.p, flows[j], t1_us=j * tau_us, vote="nearest", **kw)
                          for j in range(1, n)]
    return row


def summarise(rows: list[dict], refs: list[dict]) -> dict:
    final = np.array([r["final"] for r in rows])
    shift = np.array([r["shift"] for r in refs])
    still = shift <= 1.0 + 1e-9
    explained = np.array([r["shift"] >= max(EXPLAINED * m["final"], MOVING) and r["fine_px"] > 0
                          for r, m in zip(refs, rows)])
    mags = np.array([m["mag"] for m in rows])
    fine = np.array([r["fine_px"] for r in refs])
    fine_along = np.array([r["fine_along"] for r in refs])
    along = np.array([m["along"] for m in rows]) * np.sign(fine_along)
    posed = explained & np.array([r["round"] for r in refs])
    return {"windows": len(rows), "final": np.nanmean(final), "shift": np.nanmean(shift),
            "ratio": np.nanmean(final) / np.nanmean(shift),
            "collapse": np.nanmean([m["collapse"] for m in rows]),
            "shift_collapse": np.nanmean([r["shift_collapse"] for r in refs]),
            "zero_collapse": np.nanmean([r["zero_collapse"] for r in refs]),
            "mag": np.nanmean(mags), "shift_mag": np.nanmean(fine[~still]) if (~still).any() else 0.0,
            "explained": int(explained.sum()),
            "mag_ratio": (mags[explained].sum() / fine[explained].sum()) if explained.any() else np.nan,
            "along_ratio": (along[explained].sum() / np.abs(fine_along[explained]).sum())
            if explained.any() else np.nan,
            "round": int(posed.sum()),
            "round_ratio": (mags[posed].sum() / fine[posed].sum()) if posed.any() else np.nan,
            "still": int(still.sum()), "still_final": np.nanmean(final[still]) if still.any() else np.nan,
            "per_bin": (np.nanmean([m["per_bin"] for m in rows], 0) if "per_bin" in rows[0] else None)}


def _figure(value: float, count: int | None = None) -> str:
    """A ratio to 2 places with its window count; "–" where no window had one."""
    if count == 0 or not np.isfinite(value):
        return "–"
    return f"{value:.2f}" + (f" ({count})" if count is not None else "")


def print_table(table) -> None:
    print("\n| recording [part] | windows | model | final RFWL | best global integer shift | final / shift "
          "| collapse: model / shift / zero | mean \\|flow\\| at events: model / shift | magnitude ratio "
          "(windows) | along the determined direction | round peaks only (windows) | still windows: final |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for (rel, part, name), s in table:
        still = f"{s['still']}: {s['still_final']:.3f}" if s["still"] else "–"
        shift_mag = f"{s['shift_mag']:.2f}" if s["still"] < s["windows"] else "–"
        print(f"| {rel} [{part}] | {s['windows']} | {name} | {s['final']:.3f} | {s['shift']:.3f} | "
              f"{s['ratio']:.3f} | {s['collapse']:.3f} / {s['shift_collapse']:.3f} / {s['zero_collapse']:.3f} | "
              f"{s['mag']:.2f} / {shift_mag} | {_figure(s['mag_ratio'], s['explained'])} | "
              f"{_figure(s['along_ratio'], s['explained'])} | {_figure(s['round_ratio'], s['round'])} | "
              f"{still} |")


def time_scaled_windows(path: str, scale: float, start, end, n: int, tau_us: int,
                        min_events: int = 100) -> list[RealWindow]:
    """The windows of [first + start, first + end) after t -> first + scale·(t − first)."""
    with open_events(path) as src:
        first, height, width = src.t_start_us, src.height, src.width
        ev = src.read(first + (start or 0), src.t_end_us + 1 if end is None else first + end)
    t = np.rint((ev.t_us - first) * scale).astype(np.int64)
    window = (n - 1) * tau_us
    rng = np.random.default_rng(0)
    found = []
    for t0 in range(int(t[0]), int(t[-1]) - window + 1, window):
        near = slice(np.searchsorted(t, t0 - tau_us), np.searchsorted(t, t0 + n * tau_us))
        found.append(window_of(ev.x[near], ev.y[near], t[near], ev.p[near], t0, bins=n, tau_us=tau_us,
                               height=height, width=width, normalize="bin", min_events=min_events,
                               rng=rng, source=f"{path}@{t0}x{scale:g}"))
    return [w for w in found if w is not None]


def parts_of(rel: str, path: str, split: float) -> dict:
    if rel in WHOLE:
        return {"whole": (None, None)}
    t0, t1 = span_of(path)
    cut = int((t1 - t0) * split)
    return {"train": (None, cut), "held-out": (cut, None)}


def recordings(files: list[str], extra: str | None) -> list[tuple[str, str]]:
    """(label, path): the shared samples named, then every recording in the extra folder."""
    found = [(rel, os.path.join(REAL, rel)) for rel in files]
    if extra:
        found += [(name, os.path.join(extra, name)) for name in sorted(os.listdir(extra))
                  if os.path.isfile(os.path.join(extra, name))]
    return found


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoints", nargs="+")
    ap.add_argument("--split", type=float, default=0.62, help="share of each recording in the train part")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--files", nargs="*", default=FILES, help="shared samples (none: only --extra)")
    ap.add_argument("--per-bin", action="store_true", help="also the time-dense RFWL of every bin")
    ap.add_argument("--time-scale", type=float, default=1.0,
                    help="play the recordings S times as long first (S < 1: faster motion)")
    ap.add_argument("--extra", metavar="DIR",
                    help="also every recording in DIR (scripts/fetch_real_extra.py makes one)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    models = [(os.path.basename(c), load_checkpoint(c).eval()) for c in args.checkpoints]
    meta = models[0][1].meta
    n, tau = int(meta["bins"]), int(meta["tau_us"])
    started = time.perf_counter()
    table = []
    print(f"bins {n}, τ {tau} µs, nearest votes; train = first {args.split:.0%} of each recording"
          + (f"; time scaled by {args.time_scale:g}" if args.time_scale != 1.0 else ""))
    for rel, path in recordings(args.files, args.extra):
        if not os.path.exists(path):
            print(f"skip {rel}: absent")
            continue
        for part, (start, end) in parts_of(rel, path, args.split).items():
            try:
                windows = (load_real_windows([path], bins=n, tau_us=tau, start_us=start, end_us=end,
                                             min_events=100).windows if args.time_scale == 1.0 else
                           time_scaled_windows(path, args.time_scale, start, end, n, tau))
            except EvaedgeError as exc:
                print(f"{rel} [{part}]: {exc}")
                continue
            if not windows:
                print(f"{rel} [{part}]: no window with 100 events")
                continue
            refs = [reference(w, tau) for w in windows]
            for name, model in models:
                s = summarise([score_model(model, w, r, tau, args.per_bin) for w, r in zip(windows, refs)], refs)
                table.append(((rel, part, name), s))
                print(f"{rel} [{part}] {name}: final {s['final']:.3f} shift {s['shift']:.3f} "
                      f"({s['ratio']:.3f}x), magnitude {s['mag_ratio']:.2f}, along {s['along_ratio']:.2f}, "
                      f"round {s['round_ratio']:.2f} ({s['round']})", flush=True)
                if s["per_bin"] is not None:
                    print("   per bin: " + " ".join(f"{v:.3f}" for v in s["per_bin"]))
    print_table(table)
    print(f"\n{time.perf_counter() - started:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
