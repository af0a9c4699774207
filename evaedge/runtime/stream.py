"""FlowStream: events in, anytime flow out. Owns the recurrent state and a streaming UVG builder
(the C one when libevaedge.so is built, else numpy's: the same bins, evaedge/native/uvg_native.py).

Window chaining (DESIGN.md): the first bin of a stream is stepped with reset=1 and its flow
dropped (the incoming state is zero); it starts the window. After N−1 further bins, the last bin of
the window is also the first of the next: one reset=1 step gives the window's final flow (from the
incoming state) and starts the next window. So a frame comes out every τ without a gap, labelled
(t_us, window_start_us), bin_index 1..N−1.

With a `rectifier` (DSEC's distorted→rectified map), bins are built unnormalised at the distorted
pixel, resampled into the rectified frame and only then normalised, as the official loader does.

A time jump (an event earlier than the one before it, or a gap longer than one window) ends the
current segment — its pending bins are flushed — and starts a fresh one at the event after the jump.

Live mode (`live=True`), for a model slower than the camera: the stream stays live instead of
queueing. When stepping the oldest ready bin would bring its flow later than `latency_budget_s`
after the bin completed (default τ + 2 × the median recent step; one step more for the first frame
of a window, which waits for the step that began the window), the older ready bins are dropped
(counted in `dropped_bins`) and a new window starts at the newest (reset=1, as at a stream's first
bin; a late bin alone starts one too, so no late frame comes out). Two refinements keep the first
frame of a new window fresh: with no window open, a push that completes several bins starts the
window at its newest once the oldest is τ stale (a window's first bin gives no frame); and when the
model has been stepping for τ or more since the push arrived, its late bins are all dropped, newest
included (the camera has delivered newer ones since), and the next push starts the window. No bin
inside a window is ever skipped, so every frame is exactly the flow from its window_start_us to its
t_us. The caller must
hand over everything that has arrived in one push (drain the camera queue): the stream can only
drop to the newest bin it has been given. `clock` (t_us -> perf_counter seconds when the sensor
delivered that instant) dates each bin's completion; without it a bin completes at the push() that
completed it.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from time import perf_counter
from typing import TYPE_CHECKING, Callable

import numpy as np

from evaedge.errors import EvaedgeError
from evaedge.uvg import normalize_bin
from evaedge.native.uvg_native import resolve_builder, uvg_stream
from evaedge.runtime.timing import timer_or_null

if TYPE_CHECKING:  # session.Runtime.stream() builds a FlowStream: a runtime import would be circular
    from evaedge.runtime.session import Runtime


STEP_HISTORY = 16  # live mode: steps in the running median that predicts the next step's time
WARM_UP_STEPS = 2  # live mode: untimed steps at construction (FlowStream._warm_up)


@dataclass
class FlowFrame:
    """Flow from window_start_us to t_us (a bin centre), float32 [2,H,W] in pixels."""

    t_us: int
    window_start_us: int
    flow: np.ndarray
    bin_index: int  # position of the bin in its window, 1 .. N−1
    latency_s: float = 0.0  # wall time from this bin's completion (its push() or `clock`) to this flow


class FlowStream:
    """Push event chunks as they arrive; get FlowFrames for every bin they complete."""

    def __init__(self, runtime: Runtime, t0_us: int | None = None, height: int | None = None,
                 width: int | None = None, tau_us: int | None = None, bins: int | None = None, *,
                 backwards: str = "reset", timer=None, rectifier=None, live: bool = False,
                 latency_budget_s: float | None = None, clock: Callable[[int], float] | None = None,
                 uvg_builder: str = "auto"):
        c = runtime.contract
        self.runtime = runtime
        self.tau_us = int(tau_us or c.tau_us)
        self.bins = int(bins or c.bins_per_window)
        if self.tau_us <= 0 or self.bins < 2:
            raise ValueError("need tau_us > 0 and bins >= 2")
        if c.normalization == "window":
            raise EvaedgeError(f"{runtime.path}: model uses window normalisation, which needs the "
                               "whole window before its first bin; streaming needs a per-bin model")
        if backwards not in ("reset", "error"):
            raise ValueError("backwards must be 'reset' or 'error'")
        self.height, self.width = (int(height or c.height or 0), int(width or c.width or 0))
        if not self.height or not self.width:
            raise ValueError("a dynamic model needs the sensor height and width")
        self.rectifier = rectifier
        if rectifier is not None and (rectifier.height, rectifier.width) != (self.height, self.width):
            raise EvaedgeError(f"{rectifier.path}: rectify map is {rectifier.width}x"
                               f"{rectifier.height} but the events are {self.width}x{self.height}")
        self.model_height, self.model_width = _model_size(runtime, self.height, self.width)
        self.padded = (self.model_height, self.model_width) != (self.height, self.width)
        self._pad = np.zeros((self.model_height, self.model_width), np.float32) if self.padded else None
        runtime.session_for((self.model_height, self.model_width))  # made now: not in the first step
        self.backwards = backwards
        self.uvg_builder = resolve_builder(uvg_builder)  # "c" or "numpy": same bins (uvg_native)
        self.timer = timer_or_null(timer)
        self.live, self.latency_budget_s, self.clock = live, latency_budget_s, clock
        self._recent_steps_s: deque[float] = deque(maxlen=STEP_HISTORY)
        if live:
            self._warm_up()
        self.bins_stepped = 0
        self.dropped_bins = 0
        self.frames_emitted = 0
        self.resets = 0
        self.reset(t0_us)

    @property
    def window_us(self) -> int:
        return (self.bins - 1) * self.tau_us

    def reset(self, t0_us: int | None = None) -> None:
        """Forget state and pending events; the next segment starts at t0_us (or the next event)."""
        self._t0_us = None if t0_us is None else int(t0_us)
        self._uvg = None
        self._state = None
        self._window_start_us = None
        self._next_index = 1
        self._last_t_us = None

    def push(self, x, y, t_us, p) -> list[FlowFrame]:
        """Add events (in time order); returns the frames of every bin they complete."""
        arrival = perf_counter()
        x, y, p = np.asarray(x), np.asarray(y), np.asarray(p)
        t_us = np.asarray(t_us, np.int64)
        frames: list[FlowFrame] = []
        if t_us.size == 0:
            return frames
        cuts = self._jumps(t_us)
        for lo, hi in zip([0] + cuts, cuts + [t_us.size]):
            if lo > 0 or self._is_jump(self._last_t_us, int(t_us[0])):
                frames += self._end_segment(arrival)
                self._t0_us = int(t_us[lo])
            if self._uvg is None:
                self._start(int(t_us[lo]))
            frames += self._uvg_push(arrival, x[lo:hi], y[lo:hi], t_us[lo:hi], p[lo:hi])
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
    def _start(self, first_t_us: int) -> None:
        t0 = first_t_us if self._t0_us is None else self._t0_us
        normalize = "none" if self.rectifier is not None else self.runtime.contract.normalization
        self._uvg = uvg_stream(t0, self.tau_us, self.height, self.width, normalize=normalize,
                               builder=self.uvg_builder)
        self._t0_us = t0

    def _end_segment(self, arrival: float) -> list[FlowFrame]:
        frames = self._run_bins(self._uvg.flush(), arrival) if self._uvg is not None else []
        had = self._uvg is not None
        self.reset()
        self.resets += had
        return frames

    def _is_jump(self, prev: int | None, t: int) -> bool:
        if prev is None:
            return False
        if t < prev and self.backwards == "error":
            raise EvaedgeError(f"event time goes backwards ({t} us after {prev} us)")
        return t < prev or t - prev > self.window_us

    def _jumps(self, t_us: np.ndarray) -> list[int]:
        d = np.diff(t_us)
        back = np.flatnonzero(d < 0)
        if back.size and self.backwards == "error":
            i = int(back[0])
            raise EvaedgeError(f"event time goes backwards ({t_us[i + 1]} us after {t_us[i]} us)")
        return (np.flatnonzero((d < 0) | (d > self.window_us)) + 1).tolist()

    def _uvg_push(self, arrival, x, y, t_us, p) -> list[FlowFrame]:
        if self.live:
            self._drop_stale(int(t_us[-1]), arrival)
        t = perf_counter()
        ready = self._uvg.push(x, y, t_us, p)
        self.timer.add("uvg", perf_counter() - t)
        return self._run_bins(ready, arrival)

    def _run_bins(self, ready, arrival: float) -> list[FlowFrame]:
        frames = []
        pending = deque(ready)
        while pending:
            if self.live and self._late(pending[0][0], arrival):
                if self._newer_waiting(arrival):
                    self._drop_all(pending)  # the next push starts a window at its newest bin
                    break
                self._drop_to_newest(pending)  # alone, a late bin still starts a new window
            t_j, b = pending.popleft()
            frame = self._step(int(t_j), self._rectified(b))
            if frame is not None:
                frame.latency_s = perf_counter() - self._completed_s(frame.t_us, arrival)
                frames.append(frame)
        self.frames_emitted += len(frames)
        return frames

    def _completed_s(self, t_j: int, arrival: float) -> float:
        """Wall time at which bin t_j was complete: its support closed at t_j + τ."""
        return arrival if self.clock is None else self.clock(t_j + self.tau_us)

    def _behind(self, t_j: int, arrival: float) -> bool:
        """Live mode: would stepping bin t_j now give its flow later than the latency budget?"""
        step_s = float(np.median(self._recent_steps_s)) if self._recent_steps_s else 0.0
        budget_s = self.latency_budget_s
        if budget_s is None:
            budget_s = self.tau_us / 1e6 + 2 * step_s
        if self._window_start_us is not None and self._next_index == 1:
            budget_s += step_s  # a window's first frame may wait for the step that began it: else a
            # model slower than the budget would restart windows forever and never emit a frame
        return perf_counter() - self._completed_s(int(t_j), arrival) + step_s > budget_s

    def _late(self, t_j: int, arrival: float) -> bool:
        """Live mode: should the ready bins before the newest go? Stepping bin t_j would be too late
        (`_behind`), or no window is open and t_j completed τ or more ago: a window's first bin
        gives no frame, so starting the window at the newest bin brings its first frame sooner."""
        if self._behind(t_j, arrival):
            return True
        stale_s = perf_counter() - self._completed_s(int(t_j), arrival)
        return self._window_start_us is None and stale_s >= self.tau_us / 1e6

    def _newer_waiting(self, arrival: float) -> bool:
        """τ or more has passed since this push arrived (the model has been stepping): the camera
        has delivered newer bins than the push holds, so a window started at its newest would be
        stale before it began."""
        return perf_counter() - arrival >= self.tau_us / 1e6

    def _drop_stale(self, t_last_us: int, arrival: float) -> None:
        """Live mode, before a push: if it completes several bins and we are behind, only the newest
        is built (the others are never normalised or stepped) and a new window starts there."""
        uvg, tau = self._uvg, self.tau_us
        oldest_t = uvg.next_bin_t_us
        newest_t = uvg.t0_us + ((t_last_us - uvg.t0_us) // tau - 1) * tau  # t_j + τ <= last event
        if newest_t > oldest_t and self._late(oldest_t, arrival):
            self.dropped_bins += (newest_t - oldest_t) // tau
            uvg.drop_until(newest_t)
            self._window_start_us = None

    def _drop_all(self, pending: deque) -> None:
        """Skip every ready bin and end the window (the next push starts one at its newest bin)."""
        self.dropped_bins += len(pending)
        pending.clear()
        self._window_start_us = None

    def _drop_to_newest(self, pending: deque) -> None:
        """Skip to the newest ready bin and start a new window there (a window never skips bins)."""
        self.dropped_bins += len(pending) - 1
        while len(pending) > 1:
            pending.popleft()
        self._window_start_us = None

    def _step(self, t_j: int, b: np.ndarray) -> FlowFrame | None:
        first = self._window_start_us is None
        index = 0 if first else self._next_index
        reset = first or index == self.bins - 1
        state = self._state or self.runtime.initial_state(self.model_height, self.model_width)
        t = perf_counter()
        flow, self._state = self.runtime.step(self._model_bin(b), state, reset)
        step_s = perf_counter() - t
        self.timer.add("inference", step_s)
        self._recent_steps_s.append(step_s)
        self.bins_stepped += 1
        frame = None
        if not first:
            frame = FlowFrame(t_j, self._window_start_us, self._crop(flow), index)
        if reset:
            self._window_start_us, self._next_index = t_j, 1
        else:
            self._next_index += 1
        return frame

    def _rectified(self, b: np.ndarray) -> np.ndarray:
        """Resample a raw distorted-frame bin into the rectified frame, then normalise it."""
        if self.rectifier is None:
            return b
        t = perf_counter()
        b = self.rectifier.rectify_bin(b)
        if self.runtime.contract.normalization == "bin":
            b = normalize_bin(b)
        self.timer.add("rectify", perf_counter() - t)
        return b

    def _warm_up(self) -> None:
        """Live mode: WARM_UP_STEPS untimed steps on an empty bin now, so that the first window
        does not pay onnxruntime's first runs (their allocations: the default model's first two
        steps took 1.2-1.3x its median here, and a window's first frame waits for two steps)."""
        size = (self.model_height, self.model_width)
        state, empty = self.runtime.initial_state(*size), np.zeros(size, np.float32)
        for _ in range(WARM_UP_STEPS):
            _, state = self.runtime.step(empty, state, True)

    def _model_bin(self, b: np.ndarray) -> np.ndarray:
        if self._pad is None:
            return b
        self._pad[: self.height, : self.width] = b  # the padding stays zero, as an empty bin's
        return self._pad

    def _crop(self, flow: np.ndarray) -> np.ndarray:
        return flow[:, : self.height, : self.width] if self.padded else flow


def _model_size(runtime: Runtime, height: int, width: int) -> tuple[int, int]:
    """Model input size for this sensor; a fixed model larger than the sensor is zero-padded."""
    c = runtime.contract
    if c.dynamic:
        return c.resolve_size(height, width)
    if height > c.height or width > c.width:
        raise EvaedgeError(
            f"{runtime.path}: fixed-size model is {c.height}x{c.width} (HxW) but the events are "
            f"{height}x{width}: crop or downscale the recording (evaedge convert IN OUT.h5 --crop ... "
            f"/ --downscale K) or export a model with --dynamic")
    return c.height, c.width
