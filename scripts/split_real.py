"""Time splits of the real sample recordings for self-supervised training and held-out checks.

    python scripts/split_real.py [--real ../shared/data/real] [--out out/real] [--split 0.62]

Writes OUT/<name>_train.h5 (the first --split of each recording's time span, DSEC layout, which
`evaedge train --self-supervised` reads) and OUT/<name>_val.h5 (the rest). The two ~0.1 s samples
(gen3evt2, ncars) are too short to split and are only held out (their whole file is written as
_val). benchmarks/real_time_dense.py scores the same splits straight from the originals.
"""

from __future__ import annotations

import argparse
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

import numpy as np  # noqa: E402

from evaedge.events import read_events  # noqa: E402
from evaedge.events.dsec import write_dsec  # noqa: E402

# name: (path under --real, train share of the time span; 0: all held out)
SPLITS = {
    "davis346": ("ros2-davis346-mcap", None),
    "dvxplorer": ("dvxplorer-aedat4-tonic/sample.aedat4", None),
    "evt3db3": ("ros2-evt3-db3", None),
    "gen3evt2": ("prophesee-gen3-evt2-faery/evt2.raw", 0.0),
    "ncars": ("ncars-atis-dat-tonic/sample_ncars.dat", 0.0),
}


def main() -> int:
    here = os.path.dirname(os.path.abspath(__file__))
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--real", default=os.path.join(here, "..", "..", "shared", "data", "real"))
    ap.add_argument("--out", default="out/real")
    ap.add_argument("--split", type=float, default=0.62, help="train share of each splittable file")
    args = ap.parse_args()
    os.makedirs(args.out, exist_ok=True)
    for name, (rel, frac) in SPLITS.items():
        ev = read_events(os.path.join(args.real, rel))
        frac = args.split if frac is None else frac
        t0, t1 = int(ev.t_us[0]), int(ev.t_us[-1])
        cut = t0 + int(frac * (t1 - t0))
        for part, keep in (("train", ev.t_us < cut), ("val", ev.t_us >= cut)):
            if not keep.any():
                continue
            sub = ev[np.flatnonzero(keep)]
            out = os.path.join(args.out, f"{name}_{part}.h5")
            write_dsec(out, sub)
            print(f"{out}: {ev.width}x{ev.height}, {int(keep.sum())} events, "
                  f"{(int(sub.t_us[-1]) - int(sub.t_us[0])) / 1e3:.0f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
