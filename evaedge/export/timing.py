"""Step latency of onnxruntime sessions, measured interleaved (fair on a noisy, shared machine)."""

from __future__ import annotations

import time

import numpy as np

from .parity import iter_steps, random_bins, window_resets


def step_latency_ms(sessions: dict, contract, height: int, width: int, *, warmup: int = 5,
                    steps: int = 20, seed: int = 0) -> dict[str, np.ndarray]:
    """Per-step wall times (ms) of each session over the same rollout with evolving states."""
    bins = random_bins(warmup + steps, height, width, seed)
    resets = window_resets(len(bins), contract.bins_per_window)
    loops = {name: iter_steps(s, bins, resets, contract) for name, s in sessions.items()}
    times = {name: [] for name in sessions}
    for i in range(len(bins)):
        for name, loop in loops.items():  # interleave: drift hits every session alike
            t0 = time.perf_counter()
            next(loop)
            if i >= warmup:
                times[name].append((time.perf_counter() - t0) * 1e3)
    return {name: np.asarray(t) for name, t in times.items()}
