"""Unlabelled training data: windows of real (or any) recordings for the self-supervised loss.

Each window keeps its normalised UVG bins (the model input, precomputed as for synth data) AND its
own events (x, y, t from the window start, p) in [t0, t0 + (N−1)·τ], which the contrast loss warps.
Windows start at the first event (+ `start_us`) and every (N−1)·τ after, up to `end_us` (both
durations from the recording's first event), so a time split is two calls with different spans.
Recordings of any format `evaedge.events.open_events` reads, of any sensor size. These fixed windows
are what held-out scores use; training draws its windows from realpool.RealEventPool.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np

from evaedge.errors import EvaedgeError
from evaedge.events import open_events
from evaedge.uvg import unified_voxel_grid

STORED_EVENTS = 150_000  # per window at most (a random subset); batches subsample further


@dataclass
class RealWindow:
    bins: np.ndarray  # [N,H,W] float16
    x: np.ndarray  # uint16
    y: np.ndarray
    t_us: np.ndarray  # int32, from the window start
    p: np.ndarray  # uint8
    source: str


@dataclass
class RealWindowSet:
    windows: list[RealWindow] = field(default_factory=list)
    tau_us: int = 5000

    def __len__(self) -> int:
        return len(self.windows)


def load_real_windows(paths, *, bins: int, tau_us: int, normalize: str = "bin",
                      start_us: int | None = None, end_us: int | None = None,
                      min_events: int = 500, reader_kwargs: dict | None = None,
                      progress=None) -> RealWindowSet:
    """The windows of every recording in `paths` within [first + start, first + end). Windows with
    fewer than `min_events` events are skipped (a still scene teaches nothing); a recording with no
    usable window is an error naming it."""
    out = RealWindowSet(tau_us=tau_us)
    for path in paths:
        found = _recording_windows(os.fspath(path), bins, tau_us, normalize, start_us, end_us,
                                   min_events, reader_kwargs or {}, progress)
        if not found:
            span = f" between {(start_us or 0) / 1e6:g} s and " + (
                f"{end_us / 1e6:g} s" if end_us is not None else "the end")
            raise EvaedgeError(f"{path}: no window of {(bins - 1) * tau_us / 1e3:g} ms with at least "
                               f"{min_events} events{span}")
        out.windows.extend(found)
    return out


def _recording_windows(path, n, tau_us, normalize, start_us, end_us, min_events, reader_kwargs,
                       progress) -> list[RealWindow]:
    window_us = (n - 1) * tau_us
    with open_events(path, **(reader_kwargs or {})) as src:
        if start_us is not None and end_us is not None and end_us <= start_us:
            raise EvaedgeError(f"{path}: --end ({end_us / 1e6:g} s) is not after --start "
                               f"({start_us / 1e6:g} s)")
        first = src.t_start_us
        lo = first + (start_us or 0)
        hi = src.t_end_us if end_us is None else min(src.t_end_us, first + end_us)
        starts = list(range(lo, hi - window_us + 1, window_us))
        rng = np.random.default_rng(len(starts))
        windows = []
        for k, t0 in enumerate(starts):
            ev = src.read(max(t0 - tau_us, lo), min(t0 + n * tau_us, hi))
            window = window_of(ev.x, ev.y, ev.t_us, ev.p, t0, bins=n, tau_us=tau_us, height=src.height,
                               width=src.width, normalize=normalize, min_events=min_events, rng=rng,
                               source=f"{path}@{t0}")
            if window is not None:
                windows.append(window)
            if progress is not None:
                progress(os.path.basename(path.rstrip("/")), k + 1, len(starts))
    return windows


def window_of(x, y, t_us, p, t0: int, *, bins: int, tau_us: int, height: int, width: int,
              normalize: str, min_events: int, rng: np.random.Generator, source: str) -> RealWindow | None:
    """The window starting at t0 from events covering [t0 − τ, t0 + N·τ) (the UVG's reach), or None
    when fewer than `min_events` fall in [t0, t0 + (N−1)·τ]."""
    inside = (t_us >= t0) & (t_us <= t0 + (bins - 1) * tau_us)
    if np.count_nonzero(inside) < min_events:
        return None
    grid = unified_voxel_grid(x, y, t_us, p, t0_us=t0, tau_us=tau_us, bins=bins, height=height,
                              width=width, normalize=normalize)
    idx = np.flatnonzero(inside)
    if len(idx) > STORED_EVENTS:
        idx = np.sort(rng.choice(idx, STORED_EVENTS, replace=False))
    return RealWindow(grid.astype(np.float16), x[idx].astype(np.uint16), y[idx].astype(np.uint16),
                      (t_us[idx] - t0).astype(np.int32), p[idx].astype(np.uint8), source)
