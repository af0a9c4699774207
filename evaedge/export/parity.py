"""Parity: the shipped ONNX step loop (`evaedge.runtime.Runtime`) against the PyTorch window forward.

The loop chains windows as the runtime does (the last bin of a window is the first of the next,
stepped once with reset=1), so it checks the reset semantics too: window k's flows must equal a
fresh `forward` over that window's bins.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from evaedge.runtime import Runtime

FP32_TOLERANCE_PX = 1e-4
MIN_PARITY_BINS = 20  # the parity check steps at least this many bins (over >= 2 chained windows)
SECOND_WINDOW_BINS = 5


@dataclass(frozen=True)
class ParityReport:
    height: int
    width: int
    bins: int
    windows: int
    max_abs_px: float
    mean_abs_flow_px: float  # scale of the flows compared, so the difference means something

    def line(self) -> str:
        return (f"parity {self.height}x{self.width}: max |onnx - torch| = {self.max_abs_px:.2e} px "
                f"over {self.bins} bins / {self.windows} windows (mean |flow| "
                f"{self.mean_abs_flow_px:.3f} px)")


def window_resets(count: int, bins_per_window: int) -> np.ndarray:
    """reset[j] = 1 where a window starts: j = 0, N-1, 2(N-1), ..."""
    return (np.arange(count) % (bins_per_window - 1) == 0).astype(np.float32)


def iter_steps(runtime: Runtime, bins: np.ndarray, resets: np.ndarray):
    """The shipped step (`Runtime.feeds` then `step_feeds`, i.e. `Runtime.step`): yields
    (feeds, flow [2,H,W]) per bin, the states fed straight back."""
    state = runtime.initial_state(*bins.shape[1:])
    for b, r in zip(bins, resets):
        feeds = runtime.feeds(b, state, r)
        flow, state = runtime.step_feeds(feeds)
        yield feeds, flow


def rollout(runtime: Runtime, bins: np.ndarray, resets: np.ndarray) -> np.ndarray:
    """Flows [K,2,H,W] of the step loop over bins [K,H,W]."""
    return np.stack([flow for _, flow in iter_steps(runtime, bins, resets)])


def parity_bin_count(bins_per_window: int) -> tuple[int, int]:
    """(bins, windows): at least MIN_PARITY_BINS bins over >= 2 chained windows; the last window
    may be partial (>= SECOND_WINDOW_BINS bins past its reset bin), which keeps the dsec export
    (21 bins per window, 480x640) to 26 steps instead of 41."""
    n1 = bins_per_window - 1
    windows = max(2, math.ceil(MIN_PARITY_BINS / n1))
    tail = min(n1, max(SECOND_WINDOW_BINS, MIN_PARITY_BINS - (windows - 1) * n1))
    return (windows - 1) * n1 + tail + 1, windows


def random_bins(count: int, height: int, width: int, seed: int = 0) -> np.ndarray:
    """Sparse, roughly normalised bins (10% of pixels active), like per-bin-normalised UVG."""
    rng = np.random.default_rng(seed)
    active = rng.random((count, height, width)) < 0.1
    return (rng.standard_normal((count, height, width)) * active).astype(np.float32)


def torch_reference(model, bins: np.ndarray, bins_per_window: int) -> np.ndarray:
    """Flows at every bin from fresh `forward` calls over the chained windows (bin 0 left 0)."""
    n = bins_per_window
    flows = np.zeros((len(bins), 2) + bins.shape[1:], np.float32)
    with torch.no_grad():
        for start in range(0, len(bins) - 1, n - 1):
            window = torch.from_numpy(bins[start:start + n])[None]
            flows[start + 1:start + n] = model(window)[0, 1:].numpy()
    return flows


def check_parity(model, onnx_path, height: int, width: int, bins: np.ndarray | None = None
                 ) -> ParityReport:
    """Max abs flow difference between onnxruntime and torch (bin 0 excluded: it means nothing)."""
    runtime = Runtime(onnx_path)
    n = runtime.contract.bins_per_window
    count, windows = parity_bin_count(n)
    if bins is None:
        bins = random_bins(count, height, width)
    bins = bins[:count]
    ours = rollout(runtime, bins, window_resets(len(bins), n))
    ref = torch_reference(model, bins, n)
    return ParityReport(height, width, len(bins), windows,
                        float(np.abs(ours[1:] - ref[1:]).max()), float(np.abs(ref[1:]).mean()))
