"""flows.h5 filters: size and write time of Blosc/LZ4 (hdf5plugin) against h5py's built-in gzip and
lzf, float32 and float16, on a flows file from `evaedge run` (one frame per chunk, as FlowWriter),
and FlowWriter's own gzip chunks (shuffled and deflated by ISA-L, written with write_direct_chunk).

    python benchmarks/flows_h5_filters.py FLOWS.h5 [--repeat 3]

Prints MB per second of flow and ms per frame (median over repeats).
"""

from __future__ import annotations

import argparse
import functools
import os
import statistics
import tempfile
import time

import h5py
import hdf5plugin
import numpy as np

FILTERS = {
    "blosc-lz4+shuffle": dict(hdf5plugin.Blosc(cname="lz4", clevel=5, shuffle=hdf5plugin.Blosc.SHUFFLE)),
    "none": {},
    "lzf": dict(compression="lzf"),
    "lzf+shuffle": dict(compression="lzf", shuffle=True),
    "gzip-1+shuffle": dict(compression="gzip", compression_opts=1, shuffle=True),
    "gzip-4+shuffle": dict(compression="gzip", compression_opts=4, shuffle=True),
}


def write_flowwriter(path, flow, dtype) -> float:
    """What `evaedge run` does: FlowWriter.append per frame (its t_us/window_start_us too)."""
    from evaedge.io.flowio import FlowWriter

    t0 = time.perf_counter()
    k, _, h, w = flow.shape
    with FlowWriter(path, h, w, {"tau_us": 1, "bins_per_window": 2}, dtype=dtype) as writer:
        for i in range(k):
            writer.append(flow[i], i + 1, 0)
    return time.perf_counter() - t0


def write_h5py(path, flow, dtype, opts) -> float:
    """h5py's own filters, `opts` of create_dataset, one frame per chunk."""
    t0 = time.perf_counter()
    with h5py.File(path, "w") as f:
        k, _, h, w = flow.shape
        d = f.create_dataset("flow", (k, 2, h, w), dtype, chunks=(1, 2, h, w), **opts)
        for i in range(k):
            d[i] = flow[i]
    return time.perf_counter() - t0


# name -> write(path, flow, dtype) -> seconds
WRITERS = {name: functools.partial(write_h5py, opts=opts) for name, opts in FILTERS.items()}
WRITERS["gzip-isal+shuffle (FlowWriter)"] = write_flowwriter


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("flows")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    with h5py.File(args.flows, "r") as f:
        flow, t = f["flow"][()], f["t_us"][()]
    seconds = (t[-1] - t[0]) / 1e6 + (t[1] - t[0]) / 1e6
    print(f"{args.flows}: {flow.shape[0]} frames of {flow.shape[3]}x{flow.shape[2]}, {seconds:.2f} s")
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "f.h5")
        for dtype in ("float32", "float16"):
            for name, write in WRITERS.items():
                times = [write(path, flow, dtype) for _ in range(args.repeat)]
                mb = os.path.getsize(path) / 1e6
                ms = statistics.median(times) / flow.shape[0] * 1e3
                print(f"{dtype:8s} {name:32s} {mb / seconds:8.1f} MB/s-of-flow  {ms:6.2f} ms/frame")


if __name__ == "__main__":
    main()
