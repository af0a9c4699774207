"""RFWL of `evaedge run` on each shared real recording (no ground truth on real data).

    python benchmarks/real_rfwl.py [--model M.onnx] [--out DIR] [--tau 5ms] [--bins N]

For each file of ../shared/data/real/: `evaedge convert` first where the sensor is larger than
the model was trained at (evt2.raw 640×480 -> --downscale 2 = 320×240), then `evaedge run ...
--viz DIR`, then the RFWL (metrics.rfwl: > 1 means the flow sharpens the image of warped events)
of each window's final flow over that window's events. Prints the commands it ran and, per file,
the mean / median RFWL and the share of windows with RFWL > 1. Look at the PNGs in --out.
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


def window_rfwl(events_path: Path, flows_path: Path) -> list[float]:
    from evaedge.events import open_events
    from evaedge.flowio import read_flow_file
    from evaedge.metrics import rfwl

    pred = read_flow_file(flows_path)
    ends = {}  # the last frame of each window
    for k, w0 in enumerate(pred.window_start_us):
        if int(pred.t_us[k]) > int(w0):
            ends[int(w0)] = k
    values = []
    with open_events(events_path) as src:
        for w0, k in sorted(ends.items()):
            t1 = int(pred.t_us[k])
            ev = src.read(w0, t1 + 1)
            if len(ev) > 100:
                values.append(rfwl(ev.x, ev.y, ev.t_us, ev.p, pred.flow[k], t0_us=w0, t1_us=t1,
                                   height=src.height, width=src.width))
    return values


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--model", help="step model (default: the embedded one)")
    ap.add_argument("--out", default="real_runs", help="folder for converted files, flows, PNGs")
    ap.add_argument("--tau")
    ap.add_argument("--bins")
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
        v = np.array(window_rfwl(events, flows))
        rows.append((name, " ".join(convert or []), v))
    print(f"\n{'file':18} {'convert':14} {'windows':>7} {'RFWL mean':>9} {'median':>7} {'>1':>5}")
    for name, conv, v in rows:
        if v.size:
            print(f"{name:18} {conv:14} {v.size:7d} {np.nanmean(v):9.3f} {np.nanmedian(v):7.3f} "
                  f"{np.mean(v > 1):5.0%}")
        else:
            print(f"{name:18} {conv:14} {0:7d}   (no window with events)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
