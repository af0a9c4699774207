"""FlowStream: events in, anytime flow out. Owns a streaming UVG builder (the C one when
libevaedge.so is built, else numpy's: the same bins, evaedge/native/uvg_native.py) and hands each
bin it completes through the input steps (inputs.py: rectification, padding) to the window chain
(window.py: the recurrent state, a frame every τ).

A time jump (an event earlier than the one before it, or a gap longer than one window) ends the
current segment — its pending bins are flushed — and starts a fresh one at the event after the jump.

Live mode (`live=True`, for a model slower than the camera): before each push and each step the
stream consults its drop policy (live.LiveDropPolicy; offline live.KEEP_EVERY_BIN), which may have
it skip to the newest ready bin and start a new window there; live.py has the rules. `clock`
(t_us -> perf_counter seconds when the sensor delivered that instant) dates each bin's completion;
without it a bin completes at the push() that completed it.
"""

from __future__ import annotations

from collections import deque
from time import perf_counter
from typing import Callable

import numpy as np

from evaedge.errors import EvaedgeError
from evaedge.native.uvg_native import resolve_builder, uvg_stream
from evaedge.runtime.inputs import InputSteps
from evaedge.runtime.live import KEEP_EVERY_BIN, Drop, LiveDropPolicy
from evaedge.runtime.timing import timer_or_null
from evaedge.runtime.window import FlowFrame, StepModel, WindowChain, window_timing

__all__ = ["FlowFrame", "FlowStream", "TimeOrderError"]

BACKWARDS = ("reset", "error")  # what an event earlier than the one before it does


class TimeOrderError(EvaedgeError):
    """An event earlier than the one before it, with backwards="error"."""


class FlowStream:
    """Push event chunks as they arrive; get FlowFrames for every bin they complete.

    `height`, `width`: the sensor (default: a fixed model's size); `tau_us`, `bins`: τ and the bins
    per window (default: the model's); `backwards`: "reset" (a new segment) or "error"
    (TimeOrderError); `timer`: a StageTimer for the "uvg", "rectify" and "inference" stages;
    `rectifier`: flows in DSEC's rectified frame (inputs.py); `live`, `latency_budget_s`: the live
    drop policy (live.py); `clock`: when each bin completed (module notes); `uvg_builder`: "auto",
    "c" or "numpy"."""

    def __init__(self, runtime: StepModel, t0_us: int | None = None, height: int | None = None,
                 width: int | None = None, tau_us: int | None = None, bins: int | None = None, *,
                 backwards: str = "reset", timer=None, rectifier=None, live: bool = False,
                 latency_budget_s: float | None = None, clock: Callable[[int], float] | None = None,
                 uvg_builder: str = "auto"):
        self.runtime = runtime
        self.timing = window_timing(runtime.contract, tau_us, bins)
        _check_streamable(runtime, backwards)
        self.height, self.width = _sensor_size(runtime, height, width)
        self.timer = timer_or_null(timer)
        self.inputs = InputSteps(runtime, self.height, self.width, rectifier, self.timer)
        runtime.session_for(self.inputs.model_size)  # made now: not in the first step
        self.window = WindowChain(runtime, self.bins_per_window, self.inputs.model_size, self.timer)
        self.drop_policy = LiveDropPolicy(self.tau_us, latency_budget_s) if live else KEEP_EVERY_BIN
        self.window.warm_up(self.drop_policy.warm_up_steps)
        self.backwards, self.clock = backwards, clock
        self.uvg_builder = resolve_builder(uvg_builder)  # "c" or "numpy": same bins (uvg_native)
        self.bins_stepped = 0
        self.dropped_bins = 0
        self.frames_emitted = 0
        self.resets = 0
        self.reset(t0_us)

    @property
    def tau_us(self) -> int:
        return self.timing.tau_us

    @property
    def bins_per_window(self) -> int:
        return self.timing.bins_per_window

    @property
    def window_us(self) -> int:
        return self.timing.window_us

    def reset(self, t0_us: int | None = None) -> None:
        """Forget state and pending events; the next segment starts at t0_us (or the next event)."""
        self._t0_us = None if t0_us is None else int(t0_us)
        self._uvg = None
        self._last_t_us = None
        self.window.reset()

    def push(self, x, y, t_us, p) -> list[FlowFrame]:
        """Add events (in time order); returns the frames of every bin they complete."""
        arrival = perf_counter()
        x, y, p = np.asarray(x), np.asarray(y), np.asarray(p)
        t_us = np.asarray(t_us, np.int64)
        frames: list[FlowFrame] = []
        if t_us.size == 0:
            return frames
        starts = segment_starts(t_us, self._last_t_us, self.window_us, self.backwards)
        edges = sorted({0, *starts}) + [t_us.size]
        for lo, hi in zip(edges[:-1], edges[1:]):
            if lo in starts:
                frames += self._end_segment(arrival)
                self._t0_us = int(t_us[lo])
            frames += self._push_segment(arrival, x[lo:hi], y[lo:hi], t_us[lo:hi], p[lo:hi])
            self._last_t_us = int(t_us[hi - 1])
        return frames

    def advance_to(self, t_us: int) -> list[FlowFrame]:
        """The sensor was quiet until t_us: emit the bins that time has completed."""
        if self._uvg is None:
            return []
        arrival = perf_counter()
        return self._run_bins(self._uvg.advance_to(int(t_us)), arrival)

    def flush(self) -> list[FlowFrame]:
        """End of stream: emit the remaining bins (centre <= last event) and reset."""
        return self._end_segment(perf_counter())

    # -- internals -------------------------------------------------------------------------
    def _push_segment(self, arrival: float, x, y, t_us, p) -> list[FlowFrame]:
        """Events of one segment (no time jump inside) into its builder."""
        if self._uvg is None:
            t0 = int(t_us[0]) if self._t0_us is None else self._t0_us
            self._uvg = uvg_stream(t0, self.tau_us, self.height, self.width,
                                   normalize=self.inputs.builder_normalization, builder=self.uvg_builder)
            self._t0_us = t0
        self._skip_stale_bins(int(t_us[-1]), arrival)
        t = perf_counter()
        ready = self._uvg.push(x, y, t_us, p)
        self.timer.add("uvg", perf_counter() - t)
        return self._run_bins(ready, arrival)

    def _end_segment(self, arrival: float) -> list[FlowFrame]:
        frames = self._run_bins(self._uvg.flush(), arrival) if self._uvg is not None else []
        had = self._uvg is not None
        self.reset()
        self.resets += had
        return frames

    def _run_bins(self, ready, arrival: float) -> list[FlowFrame]:
        frames = []
        pending = deque(ready)
        while pending:
            drop = self.drop_policy.what_to_drop(self._stale_s(pending[0][0], arrival),
                                               perf_counter() - arrival, self.window)
            if drop is not Drop.NONE:
                self._drop_ready(pending, keep_newest=drop is Drop.TO_NEWEST)
                if not pending:
                    break  # the next push starts a window at its newest bin
            t_j, b = pending.popleft()
            frame = self._step(int(t_j), b)
            if frame is not None:
                frame.latency_s = perf_counter() - self._completed_s(frame.t_us, arrival)
                frames.append(frame)
        self.frames_emitted += len(frames)
        return frames

    def _step(self, t_j: int, b: np.ndarray) -> FlowFrame | None:
        frame = self.window.step(t_j, self.inputs.bin(b))
        self.drop_policy.record_step(self.window.last_step_s)
        self.bins_stepped += 1
        if frame is not None:
            frame.flow = self.inputs.flow(frame.flow)
        return frame

    def _completed_s(self, t_j: int, arrival: float) -> float:
        """Wall time at which bin t_j was complete: its support closed at t_j + τ."""
        return arrival if self.clock is None else self.clock(t_j + self.tau_us)

    def _stale_s(self, t_j: int, arrival: float) -> float:
        """How long ago bin t_j was complete."""
        return perf_counter() - self._completed_s(int(t_j), arrival)

    def _skip_stale_bins(self, t_last_us: int, arrival: float) -> None:
        """Before a push: if it completes several bins and the policy finds the oldest late, only
        the newest is built (the others are never normalised or stepped) and a window starts there."""
        uvg, tau = self._uvg, self.tau_us
        oldest_t = uvg.next_bin_t_us
        newest_t = uvg.t0_us + ((t_last_us - uvg.t0_us) // tau - 1) * tau  # t_j + τ <= last event
        if newest_t > oldest_t and self.drop_policy.late(self._stale_s(oldest_t, arrival), self.window):
            self.dropped_bins += (newest_t - oldest_t) // tau
            uvg.drop_until(newest_t)
            self.window.close()

    def _drop_ready(self, pending: deque, keep_newest: bool) -> None:
        """Skip the ready bins (but the newest, which then starts a window: a window never skips
        bins) and end the window."""
        keep = 1 if keep_newest else 0
        if len(pending) <= keep:
            return  # nothing to skip: restarting the window at this bin would only cost its frame
        self.dropped_bins += len(pending) - keep
        while len(pending) > keep:
            pending.popleft()
        self.window.close()


def segment_starts(t_us: np.ndarray, prev_t_us: int | None, window_us: int,
                   backwards: str = "reset") -> list[int]:
    """Indices of the events that start a new segment: earlier than the event before them, or more
    than a window after it (index 0 compares with `prev_t_us`, the last event pushed before).
    backwards="error": TimeOrderError at the first event earlier than the one before it."""
    if prev_t_us is None:
        d, offset = np.diff(t_us), 1
    else:
        d, offset = np.diff(t_us, prepend=np.int64(prev_t_us)), 0
    back = np.flatnonzero(d < 0)
    if back.size and backwards == "error":
        i = int(back[0]) + offset
        before = int(t_us[i - 1]) if i > 0 else prev_t_us
        raise TimeOrderError(f"event time goes backwards ({int(t_us[i])} us after {before} us)")
    return (np.flatnonzero((d < 0) | (d > window_us)) + offset).tolist()


def _check_streamable(runtime: StepModel, backwards: str) -> None:
    if runtime.contract.normalization == "window":
        raise EvaedgeError(f"{runtime.path}: model uses window normalisation, which needs the "
                           "whole window before its first bin; streaming needs a per-bin model")
    if backwards not in BACKWARDS:
        raise ValueError(f"backwards must be one of {BACKWARDS}")


def _sensor_size(runtime: StepModel, height: int | None, width: int | None) -> tuple[int, int]:
    c = runtime.contract
    size = (int(height or c.height or 0), int(width or c.width or 0))
    if not all(size):
        raise ValueError("a dynamic model needs the sensor height and width")
    return size
