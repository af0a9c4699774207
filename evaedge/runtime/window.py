"""Windows of N bins every τ: their timing, and their chaining through the model's recurrent state.

Window chaining (docs/design.md, "Windows and anytime output"): the first bin of a stream is
stepped with reset=1 and its flow dropped (the incoming state is zero); it starts the window. After
N−1 further bins, the last bin of the window is also the first of the next: one reset=1 step gives
the window's final flow (from the incoming state) and starts the next window. So a frame comes out
every τ without a gap, labelled (t_us, window_start_us), bin_index 1..N−1.
"""

from __future__ import annotations

from dataclasses import dataclass
from time import perf_counter
from typing import Protocol

import numpy as np

from evaedge.contract import Contract
from evaedge.units import MAX_TAU_US, MIN_TAU_US, format_duration
from evaedge.runtime.timing import timer_or_null


class StepModel(Protocol):
    """What the stream needs of a model: session.Runtime, or a wrapper of one (live.SlowRuntime)."""

    path: str
    contract: Contract

    def step(self, bin: np.ndarray, state: dict, reset: bool = False) -> tuple[np.ndarray, dict]: ...

    def initial_state(self, height: int | None = None, width: int | None = None) -> dict: ...

    def session_for(self, size: tuple[int, int]): ...


@dataclass(frozen=True)
class WindowTiming:
    """τ (the bin spacing) and N (bins per window): a window spans (N−1)·τ."""

    tau_us: int
    bins_per_window: int

    @property
    def window_us(self) -> int:
        return (self.bins_per_window - 1) * self.tau_us


class WindowTimingError(ValueError):
    """Options that make no window; `option` names the one at fault (tau_us, bins_per_window or
    window_us), so that the CLI can point at its flag."""

    def __init__(self, message: str, option: str):
        super().__init__(message)
        self.option = option


def window_timing(contract: Contract, tau_us: int | None = None, bins_per_window: int | None = None,
                  window_us: int | None = None) -> WindowTiming:
    """The run's τ and N: the options given, else the model's. `window_us`, the window length
    (N−1)·τ, is another way to give N."""
    tau = contract.tau_us if tau_us is None else int(tau_us)
    if not MIN_TAU_US <= tau <= MAX_TAU_US:
        raise WindowTimingError(f"τ must be at least {format_duration(MIN_TAU_US)} and at most "
                                f"{format_duration(MAX_TAU_US)}, got {tau} us", "tau_us")
    if bins_per_window is not None and window_us is not None:
        raise WindowTimingError("give the bins per window or the window length, not both",
                                "bins_per_window")
    if window_us is not None:
        if window_us <= 0 or window_us % tau:
            raise WindowTimingError(f"a window of {format_duration(window_us)} is not a positive "
                                    f"multiple of τ = {format_duration(tau)}", "window_us")
        bins_per_window = window_us // tau + 1
    bins = contract.bins_per_window if bins_per_window is None else int(bins_per_window)
    if bins < 2:
        raise WindowTimingError(f"a window needs at least 2 bins, got {bins}", "bins_per_window")
    return WindowTiming(tau, bins)


@dataclass
class FlowFrame:
    """Flow from window_start_us to t_us (a bin centre), float32 [2,H,W] in pixels."""

    t_us: int
    window_start_us: int
    flow: np.ndarray
    bin_index: int  # position of the bin in its window, 1 .. N−1
    latency_s: float = 0.0  # wall time from this bin's completion (its push() or `clock`) to this flow


class WindowChain:
    """Steps bins in order through `model` at `model_size` (H, W), chaining windows of
    `bins_per_window` bins (module notes); the step time goes to `timer` as "inference"."""

    def __init__(self, model: StepModel, bins_per_window: int, model_size: tuple[int, int],
                 timer=None):
        self.model, self.bins_per_window, self.model_size = model, bins_per_window, model_size
        self.timer = timer_or_null(timer)
        self.last_step_s = 0.0
        self.reset()

    @property
    def is_open(self) -> bool:
        return self.window_start_us is not None

    @property
    def awaiting_first_frame(self) -> bool:
        """A window has started and its first frame is the next step's."""
        return self.is_open and self.next_index == 1

    def close(self) -> None:
        """End the window: the next bin starts one (reset=1, as at a stream's first bin)."""
        self.window_start_us = None

    def reset(self) -> None:
        """Forget the recurrent state and the window."""
        self._state = None
        self.next_index = 1
        self.close()

    def step(self, t_j: int, model_bin: np.ndarray) -> FlowFrame | None:
        """Step bin t_j; its frame (flow at the model size), or None for a window's first bin."""
        first = not self.is_open
        index = 0 if first else self.next_index
        reset = first or index == self.bins_per_window - 1
        state = self._state or self.model.initial_state(*self.model_size)
        t = perf_counter()
        flow, self._state = self.model.step(model_bin, state, reset)
        self.last_step_s = perf_counter() - t
        self.timer.add("inference", self.last_step_s)
        frame = None if first else FlowFrame(t_j, self.window_start_us, flow, index)
        if reset:
            self.window_start_us, self.next_index = t_j, 1
        else:
            self.next_index += 1
        return frame

    def warm_up(self, steps: int) -> None:
        """Untimed steps on an empty bin, the state left alone: the first window then does not
        pay onnxruntime's first runs (their allocations: the default model's first two steps took
        1.2-1.3x its median here, and a window's first frame waits for two steps)."""
        state, empty = self.model.initial_state(*self.model_size), np.zeros(self.model_size, np.float32)
        for _ in range(steps):
            _, state = self.model.step(empty, state, True)
