"""RFWL of `evaedge run` on each shared real recording (no ground truth on real data).

    python benchmarks/real_rfwl.py [--model M.onnx] [--out DIR] [--tau 5ms] [--bins N]

For each file of ../shared/data/real/: `evaedge convert` first where the sensor is larger than
the model was trained at (evt2.raw 640×480 -> --downscale 2 = 320×240), then `evaedge run ...
--viz DIR`, then the RFWL (metrics.rfwl: > 1 means the flow sharpens the image of warped events)
of each window's final flow over that window's events. Prints the commands it ran and, per file,
the mean / median RFWL of the final flows of full windows, the share > 1, two controls (flow
reversed, flow x4) and the mean RFWL over every frame. Look at the PNGs in --out.

--oracle adds a yardstick: per window, the RFWL of the best block-constant *integer* flow
(16×16 blocks, each block's displacement searched over -6..6 px to maximise the sharpness of its
own warped events; integer shifts avoid the bilinear splat blur). It tells how far above 1 any
flow can get on these windows (slow, sub-pixel motion leaves little room).
"""

from __future__ import annotations

import argparse
import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np

REAL = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real"
FILES = [  # (name, path under REAL, convert options or None)
    ("evt2.raw", "prophesee-gen3-evt2-faery/evt2.raw", ["--downscale", "2"]),
    ("sample.aedat4", "dvxplorer-aedat4-tonic/sample.aedat4", None),
    ("sample_ncars.dat", "ncars-atis-dat-tonic/sample_ncars.dat", None),
]


def sh(cmd: list[str]) -> None:
    print("$ " + shlex.join(cmd), flush=True)
    subprocess.run(cmd, check=True)


def _sum_sq_splat(xw, yw, height, width) -> float:
    """Σ IWE² of points splatted bilinearly, clamped into a one-pixel border. Not metrics._splat,
    which drops points off the image: with it the search picks other shifts and the yardstick
    reads 1.085 / 1.023 / 1.000 instead of the 1.109 / 1.030 / 1.030 that README quotes."""
    x0, y0 = np.floor(xw), np.floor(yw)
    fx, fy = xw - x0, yw - y0
    img = np.zeros((height + 2) * (width + 2))
    for dx, dy, w in ((0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)), (0, 1, (1 - fx) * fy),
                      (1, 1, fx * fy)):
        xi = np.clip(x0 + dx + 1, 0, width + 1).astype(np.intp)
        yi = np.clip(y0 + dy + 1, 0, height + 1).astype(np.intp)
        img += np.bincount(yi * (width + 2) + xi, w, minlength=img.size)
    return float((img ** 2).sum())


def oracle_flow(ev, t0_us, t1_us, height, width, block=16, reach=6) -> np.ndarray:
    """Block-constant integer flow maximising each block's contrast (see --oracle)."""
    alpha = (ev.t_us - t0_us) / float(t1_us - t0_us)
    x, y = ev.x.astype(np.float64), ev.y.astype(np.float64)
    flow = np.zeros((2, height, width))
    bid = (ev.y.astype(np.intp) // block) * 10_000 + ev.x.astype(np.intp) // block
    shifts = np.arange(-reach, reach + 1)
    for b in np.unique(bid):
        m = bid == b
        if m.sum() < 10:
            continue
        score = {(dx, dy): _sum_sq_splat(x[m] - alpha[m] * dx, y[m] - alpha[m] * dy, height, width)
                 for dx in shifts for dy in shifts}
        dx, dy = max(score, key=score.get)
        j, i = divmod(int(b), 10_000)
        flow[:, j * block:(j + 1) * block, i * block:(i + 1) * block] = np.array([dx, dy])[:, None, None]
    return flow


def window_rfwl(events_path: Path, flows_path: Path, oracle: bool = False) -> dict[str, np.ndarray]:
    """Per full window: RFWL of the final flow, of every frame's flow, and two controls.

    Controls tell a sub-pixel blur from a wrong flow: the bilinear splat of events moved by a
    fraction of a pixel lowers the IWE variance, so RFWL < 1 for any small flow. `neg` (flow
    reversed) should score below the flow if its direction is right; `x4` (flow scaled by 4)
    above it if the direction is right but the magnitude too small."""
    from evaedge.events import open_events
    from evaedge.io.flowio import read_flow_file
    from evaedge.evaluation.metrics import rfwl

    pred = read_flow_file(flows_path)
    last_bin = int(pred.attrs["bins_per_window"]) - 1
    out = {"final": [], "neg": [], "x4": [], "frames": [], "oracle": []}
    with open_events(events_path) as src:
        def score(w0, t1, flow):
            ev = src.read(w0, t1 + 1)
            if len(ev) <= 100:  # too few events for a variance
                return float("nan")
            return rfwl(ev.x, ev.y, ev.t_us, ev.p, flow, t0_us=w0, t1_us=t1,
                        height=src.height, width=src.width)

        for k in range(len(pred.t_us)):
            w0, t1 = int(pred.window_start_us[k]), int(pred.t_us[k])
            if t1 <= w0:
                continue
            out["frames"].append(score(w0, t1, pred.flow[k]))
            if int(pred.bin_index[k]) == last_bin:  # full windows only: a partial one has no final flow
                out["final"].append(out["frames"][-1])
                out["neg"].append(score(w0, t1, -pred.flow[k]))
                out["x4"].append(score(w0, t1, 4 * pred.flow[k]))
                if oracle:
                    ev = src.read(w0, t1 + 1)
                    out["oracle"].append(score(w0, t1, oracle_flow(ev, w0, t1, src.height,
                                                                   src.width)))
    return {k: np.array(v, np.float64) for k, v in out.items()}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--model", help="step model (default: the embedded one)")
    ap.add_argument("--out", default="real_runs", help="folder for converted files, flows, PNGs")
    ap.add_argument("--tau")
    ap.add_argument("--bins")
    ap.add_argument("--oracle", action="store_true",
                    help="also the RFWL of the best block-constant integer flow (slow)")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    extra = [o for k, v in (("--model", args.model), ("--tau", args.tau), ("--bins", args.bins))
             if v for o in (k, v)]
    rows = []
    for name, rel, convert in FILES:
        src = REAL / rel
        if not src.exists():
            print(f"skip {name}: {src} absent")
            continue
        events = src
        if convert:
            events = out / f"{Path(name).stem}_converted.h5"
            sh(["evaedge", "convert", str(src), str(events), *convert])
        flows = out / f"{Path(name).stem}_flows.h5"
        sh(["evaedge", "run", str(events), "-o", str(flows), "--viz", str(out / Path(name).stem),
            *extra])
        v = window_rfwl(events, flows, args.oracle)
        with open_size(events) as (w, h):
            rows.append((name, f"{w}x{h}", " ".join(convert or []) or "-", v))
    print(f"\n{'file':17} {'sensor':8} {'convert':14} {'windows':>7} {'final mean':>10} {'median':>7} "
          f"{'>1':>5} {'neg mean':>8} {'x4 mean':>8} {'frames':>6} {'frames mean':>11}"
          + (f" {'oracle mean':>11}" if args.oracle else ""))
    for name, size, conv, v in rows:
        f = v["final"][np.isfinite(v["final"])]
        if not f.size:
            print(f"{name:17} {size:8} {conv:14} {0:7d}   (no full window with events)")
            continue
        print(f"{name:17} {size:8} {conv:14} {f.size:7d} {f.mean():10.3f} {np.median(f):7.3f} "
              f"{np.mean(f > 1):5.0%} {np.nanmean(v['neg']):8.3f} {np.nanmean(v['x4']):8.3f} "
              f"{v['frames'].size:6d} {np.nanmean(v['frames']):11.3f}"
              + (f" {np.nanmean(v['oracle']):11.3f}" if args.oracle else ""))
    return 0


class open_size:
    """(width, height) of an event file, as the model sees it."""

    def __init__(self, path):
        from evaedge.events import open_events
        self.src = open_events(path)

    def __enter__(self):
        s = self.src.__enter__()
        return s.width, s.height

    def __exit__(self, *exc):
        return self.src.__exit__(*exc)


if __name__ == "__main__":
    sys.exit(main())
