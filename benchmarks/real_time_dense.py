"""Time-dense RFWL per bin index on real recordings (the paper's Fig. 7 form), with time splits.

    python benchmarks/real_time_dense.py CKPT [CKPT2 ...] [--split 0.62] [--vote nearest] [--threads 1]

For each file of ../shared/data/real/ (ROS 2 bags once the reader opens them) and each part of a
time split (train: the first --split of the recording, held-out: the rest), every window of the
checkpoint's bins/τ is run through the model (torch, full sensor padded to /32) and scored on its
own events: per bin j, the RFWL of F(t0 -> t_j) on the events in [t0, t_j]; beside it, the same for
the final flow interpolated linearly in time (j/(N-1)·F_final, what a final-only estimator gives),
and for the final bin the best single global integer shift (brute force, |d| <= 10 px) and the
share of windows the model beats it. RFWL with nearest-pixel votes by default (docs/rfwl.md).
Several checkpoints: one table each, on the same windows (e.g. before and after `evaedge adapt`).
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
from evaedge.evaluation.metrics import rfwl  # noqa: E402
from evaedge.models import load_checkpoint  # noqa: E402
from evaedge.models.realdata import load_real_windows  # noqa: E402
from evaedge.evaluation.events_report import best_global_shift  # noqa: E402

REAL = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "shared", "data", "real")
FILES = ["prophesee-gen3-evt2-faery/evt2.raw", "dvxplorer-aedat4-tonic/sample.aedat4",
         "ncars-atis-dat-tonic/sample_ncars.dat", "ros2-davis346-mcap", "ros2-evt3-db3"]
# ~0.1 s samples, too short to split: scored whole; the default model's recipe never trains on them
# (scripts/split_real.py)
WHOLE = ["prophesee-gen3-evt2-faery/evt2.raw", "ncars-atis-dat-tonic/sample_ncars.dat"]


def span_of(path: str) -> tuple[int, int]:
    from evaedge.events import open_events
    with open_events(path) as src:
        return src.t_start_us, src.t_end_us


@torch.no_grad()
def score_windows(model, windows, tau_us: int, vote: str, radius: int) -> dict:
    per_bin, interp, final, peer = [], [], [], []
    for win in windows.windows:
        n, h, w = win.bins.shape
        bins = torch.from_numpy(win.bins.astype(np.float32))[None]
        flows = model(torch.nn.functional.pad(bins, (0, -w % 32, 0, -h % 32)))[0, :, :, :h, :w].numpy()
        t = win.t_us.astype(np.int64)
        row, row_i = [], []
        for j in range(1, n):
            kw = dict(t0_us=0, t1_us=j * tau_us, height=h, width=w, vote=vote)
            row.append(rfwl(win.x, win.y, t, win.p, flows[j], **kw))
            row_i.append(rfwl(win.x, win.y, t, win.p, flows[-1] * j / (n - 1), **kw))
        per_bin.append(row)
        interp.append(row_i)
        final.append(row[-1])
        peer.append(best_global_shift(win.x, win.y, t, win.p, t0_us=0, t1_us=(n - 1) * tau_us, height=h,
                                      width=w, radius=radius, vote=vote)[0])
    per_bin, interp = np.array(per_bin), np.array(interp)
    final, peer = np.array(final), np.array(peer)
    still = peer <= 1.0 + 1e-9  # the peer finds no motion
    return {"windows": len(final), "per_bin": np.nanmean(per_bin, 0), "interp": np.nanmean(interp, 0),
            "final": float(np.nanmean(final)), "peer": float(np.nanmean(peer)),
            "beats": float(np.mean(final > peer)),
            "still_final": float(np.nanmean(final[still])) if still.any() else float("nan"),
            "still": int(still.sum())}


def print_summary(rows) -> None:
    """The held-out parts against issue 11's goals: final >= peer; >= 0.97 on still windows."""
    print("\nheld-out | model | windows | final | peer | final >= peer | still windows | still final >= 0.97")
    for rel, name, r in rows:
        still_ok = "-" if not r["still"] else ("yes" if r["still_final"] >= 0.97 else "NO")
        print(f"{rel} | {name} | {r['windows']} | {r['final']:.3f} | {r['peer']:.3f} | "
              f"{'yes' if r['final'] >= r['peer'] else 'NO'} | {r['still']} | {still_ok}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoints", nargs="+")
    ap.add_argument("--split", type=float, default=0.62,
                    help="share of each recording in the train part (scripts/split_real.py: 0.62)")
    ap.add_argument("--vote", default="nearest", choices=("nearest", "bilinear"))
    ap.add_argument("--radius", type=int, default=10)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--files", nargs="+", default=FILES)
    ap.add_argument("--whole", nargs="*", default=WHOLE,
                    help="files scored whole as held-out (not split: never trained on)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    models = [(c, load_checkpoint(c)) for c in args.checkpoints]
    meta = models[0][1].meta
    n, tau = int(meta["bins"]), int(meta["tau_us"])
    started = time.perf_counter()
    summary = []
    print(f"bins {n}, τ {tau} µs, vote {args.vote}; split: train = first {args.split:.0%} of each file")
    for rel in args.files:
        path = os.path.join(REAL, rel)
        if not os.path.exists(path):
            print(f"skip {rel}: absent")
            continue
        t0, t1 = span_of(path)
        cut = int((t1 - t0) * args.split)
        spans = ({"held-out (whole)": (None, None)} if rel in args.whole
                 else {"train": (None, cut), "held-out": (cut, None)})
        for part, (start, end) in spans.items():
            try:
                windows = load_real_windows([path], bins=n, tau_us=tau, start_us=start, end_us=end,
                                            min_events=100)
            except EvaedgeError as exc:
                print(f"{rel} [{part}]: {exc}")
                continue
            for name, model in models:
                r = score_windows(model, windows, tau, args.vote, args.radius)
                if part.startswith("held-out"):
                    summary.append((rel, os.path.basename(name), r))
                print(f"{rel} [{part}, {r['windows']} windows] {os.path.basename(name)}: final {r['final']:.3f}, "
                      f"peer {r['peer']:.3f}, beats peer {r['beats']:.0%}; still windows ({r['still']}): "
                      f"{r['still_final']:.3f}")
                print("   per bin  model: " + " ".join(f"{v:.3f}" for v in r["per_bin"]))
                print("   per bin interp: " + " ".join(f"{v:.3f}" for v in r["interp"]))
    print_summary(summary)
    print(f"{time.perf_counter() - started:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
