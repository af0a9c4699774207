"""Step latency of runtimes (`evaedge.runtime.Runtime`), measured interleaved (fair on a noisy, shared machine).

clock="wall": elapsed time, what a user sees (disturbed by every other process on the machine).
clock="cpu": CPU time of the calling thread; with single-threaded sessions (intra_op_num_threads=1,
where onnxruntime runs every kernel in the caller's thread) it is the work itself, nearly
independent of other load: the robust way to compare variants on a busy machine.
"""

from __future__ import annotations

import time

import numpy as np

from evaedge.export.parity import iter_steps, random_bins, window_resets

CLOCKS = {"wall": time.perf_counter, "cpu": time.thread_time}


def step_latency_ms(runtimes: dict, contract, height: int, width: int, *, warmup: int = 5,
                    steps: int = 20, seed: int = 0, clock: str = "wall") -> dict[str, np.ndarray]:
    """Per-step times (ms) of each runtime over the same rollout with evolving states."""
    now = CLOCKS[clock]
    bins = random_bins(warmup + steps, height, width, seed)
    resets = window_resets(len(bins), contract.bins_per_window)
    loops = {name: iter_steps(rt, bins, resets) for name, rt in runtimes.items()}
    times = {name: [] for name in runtimes}
    for i in range(len(bins)):
        for name, loop in loops.items():  # interleave: drift hits every session alike
            t0 = now()
            next(loop)
            if i >= warmup:
                times[name].append((now() - t0) * 1e3)
    return {name: np.asarray(t) for name, t in times.items()}
