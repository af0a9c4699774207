"""HDF5 outputs through evaedge.fileio.FaultLatch (h5py's file-object driver, which lets a write
fault end cleanly) against HDF5 writing to the path itself (its sec2 driver, as before).

    python benchmarks/bench_fault_latch.py [--rounds 5] [--frames 80] [--events 3000000]

Two writers: a flows.h5 FlowWriter (640×480 float32 frames, the writer thread as `run` uses it)
and a DSEC-layout DsecWriter (`convert`). The two ways alternate round by round in one process;
prints the median seconds of each and their ratio (latch / path).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from evaedge.events.dsec import write_dsec  # noqa: E402
from evaedge.fileio import AtomicOutput  # noqa: E402
from evaedge.io.flowio import FlowWriter  # noqa: E402
from fuzz.seeds import random_events  # noqa: E402


def _to_the_path(output: AtomicOutput):
    return output.tmp  # h5py opens the name itself (sec2)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--frames", type=int, default=80)
    ap.add_argument("--events", type=int, default=3_000_000)
    args = ap.parse_args()
    yy, xx = np.mgrid[0:480, 0:640]
    frames = [np.stack([np.sin(xx / 40 + k) * 3, np.cos(yy / 30 - k) * 2]).astype(np.float32)
              for k in range(8)]
    events = random_events(args.events, (640, 480), seed=2, duration_us=3_000_000)

    def flows(folder: str) -> None:
        with FlowWriter(f"{folder}/f.h5", 480, 640, {"tau_us": 5000, "bins_per_window": 5}) as w:
            for k in range(args.frames):
                w.append(frames[k % 8], 1000 + k * 5000, 1000)

    def dsec(folder: str) -> None:
        write_dsec(f"{folder}/e.h5", events)

    latched, seconds = AtomicOutput.open_latched, {}
    for _ in range(args.rounds):
        for way, opener in (("latch", latched), ("path", _to_the_path)):
            AtomicOutput.open_latched = opener
            for job in (flows, dsec):
                with tempfile.TemporaryDirectory() as folder:
                    start = time.perf_counter()
                    job(folder)
                    seconds.setdefault((job.__name__, way), []).append(time.perf_counter() - start)
    AtomicOutput.open_latched = latched
    print("| writer | through the latch | to the path | ratio |\n|---|---:|---:|---:|")
    for job in ("flows", "dsec"):
        a, b = (statistics.median(seconds[(job, way)]) for way in ("latch", "path"))
        print(f"| {job} | {a:.3f} s | {b:.3f} s | ×{a / b:.3f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
