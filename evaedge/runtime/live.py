"""Live mode: the drop policy a FlowStream consults when the model is slower than the camera, the
real-time replay (`evaedge run --realtime`) and the live statistics it reports (`--stats`).

The drop policy (`LiveDropPolicy`, `FlowStream(live=True)`): the stream stays live instead of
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
t_us. The caller must hand over everything that has arrived in one push (drain the camera queue):
the stream can only drop to the newest bin it has been given. Offline (`live=False`) the stream
consults `KEEP_EVERY_BIN`, which never drops.

The replay: a recording is handed to the stream as a camera would hand it over: stream time runs
with the wall clock from the moment the replay starts, events come in packets of `packet_us` that
are delivered when their packet has ended, and whatever is due when the runtime comes back from a
step is pushed at once (the camera queue drained), followed by `advance_to` the delivered time (a
quiet sensor still moves time forward). The FlowStream runs in live mode with this replay's clock,
so a bin's latency runs from the wall time its support closed (t_j + τ delivered) to its flow.
"""

from __future__ import annotations

import json
from collections import deque
from enum import Enum
from time import perf_counter, sleep

import numpy as np

from evaedge.events.array import EventArray
from evaedge.fileio import atomic_output
from evaedge.runtime.timing import percentiles_ms


STEP_HISTORY = 16  # steps in the running median that predicts the next step's time
WARM_UP_STEPS = 2  # untimed steps when a live stream is made (window.WindowChain.warm_up)


class Drop(Enum):
    """What to do with the bins a push has made ready, oldest first."""

    NONE = "none"  # step them all
    TO_NEWEST = "to_newest"  # skip to the newest and start a window there
    ALL = "all"  # skip them all: the next push starts a window at its newest bin


class LiveDropPolicy:
    """The live mode's drops (module notes). The stream asks it about a bin by how long ago the
    bin completed (`stale_s`) and the state of its window (a window.WindowChain); it tells the
    policy each step's time (`record_step`)."""

    warm_up_steps = WARM_UP_STEPS

    def __init__(self, tau_us: int, latency_budget_s: float | None = None):
        self.tau_s, self.latency_budget_s = tau_us / 1e6, latency_budget_s
        self._recent_steps_s: deque[float] = deque(maxlen=STEP_HISTORY)

    def record_step(self, seconds: float) -> None:
        self._recent_steps_s.append(seconds)

    def behind(self, stale_s: float, window) -> bool:
        """Would stepping a bin completed `stale_s` ago give its flow later than the budget?"""
        step_s = float(np.median(self._recent_steps_s)) if self._recent_steps_s else 0.0
        budget_s = self.latency_budget_s
        if budget_s is None:
            budget_s = self.tau_s + 2 * step_s
        if window.awaiting_first_frame:
            budget_s += step_s  # a window's first frame may wait for the step that began it: else a
            # model slower than the budget would restart windows forever and never emit a frame
        return stale_s + step_s > budget_s

    def late(self, stale_s: float, window) -> bool:
        """Should the ready bins before the newest go? Stepping the oldest would be too late
        (`behind`), or no window is open and it completed τ or more ago: a window's first bin
        gives no frame, so starting the window at the newest bin brings its first frame sooner."""
        return self.behind(stale_s, window) or (not window.is_open and stale_s >= self.tau_s)

    def what_to_drop(self, stale_s: float, busy_s: float, window) -> Drop:
        """The oldest ready bin completed `stale_s` ago, the push arrived `busy_s` ago. After τ
        or more of stepping, the camera has delivered newer bins than the push holds: a window
        started at its newest would be stale before it began."""
        if not self.late(stale_s, window):
            return Drop.NONE
        return Drop.ALL if busy_s >= self.tau_s else Drop.TO_NEWEST


class KeepEveryBin:
    """Offline: every bin is stepped, however late."""

    warm_up_steps = 0

    def record_step(self, seconds: float) -> None:
        pass

    def late(self, stale_s: float, window) -> bool:
        return False

    def what_to_drop(self, stale_s: float, busy_s: float, window) -> Drop:
        return Drop.NONE


KEEP_EVERY_BIN = KeepEveryBin()


class SlowRuntime:
    """`inner` (a Runtime) with every step `delay_s` slower: a model that cannot keep up with τ,
    to see the live policy at work (tests, benchmarks/bench_live.py)."""

    def __init__(self, inner, delay_s: float):
        self.inner, self.delay_s = inner, delay_s

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def step(self, bin, state, reset=False):
        sleep(self.delay_s)
        return self.inner.step(bin, state, reset)


class ReplayClock:
    """Stream time ↔ wall time for a replay at the recording's own speed, starting at `base_us`."""

    def __init__(self, base_us: int, packet_us: int):
        self.base_us, self.packet_us = int(base_us), int(packet_us)
        self.wall0_s = perf_counter()

    def start(self) -> None:
        self.wall0_s = perf_counter()

    def wall_s(self, t_us: int) -> float:
        """perf_counter time at which stream time t_us is reached."""
        return self.wall0_s + (t_us - self.base_us) / 1e6

    def delivered_s(self, t_us: int) -> float:
        """When the instant t_us reached the runtime: at the end of the packet holding it."""
        return self.wall_s(self._edge_at_or_after(t_us))

    def delivered_us(self) -> int:
        """Stream time delivered by now: the last packet edge the wall clock has passed."""
        elapsed_us = int((perf_counter() - self.wall0_s) * 1e6)
        return self.base_us + elapsed_us // self.packet_us * self.packet_us

    def wait_for_next_packet(self, after_us: int) -> int:
        """Sleep until a packet edge beyond `after_us` has been delivered; returns the delivered time."""
        now_us = self.delivered_us()
        if now_us <= after_us:
            sleep(max(0.0, self.wall_s(self._edge_at_or_after(after_us + 1)) - perf_counter()))
            now_us = max(self.delivered_us(), self._edge_at_or_after(after_us + 1))
        return now_us

    def _edge_at_or_after(self, t_us: int) -> int:
        d = t_us - self.base_us
        return self.base_us + -(-d // self.packet_us) * self.packet_us


class EventFeed:
    """Events of a chunk iterator handed out by time: `take_until(t)` gives those with t_us < t."""

    def __init__(self, chunks, width: int, height: int):
        self._chunks, self.width, self.height = chunks, width, height
        self._buffer = EventArray.empty(width, height)
        self._read_until_us: int | None = None
        self.exhausted = False

    def take_until(self, t_us: int) -> EventArray:
        parts = []
        while True:
            cut = int(np.searchsorted(self._buffer.t_us, t_us, side="left"))
            if cut:
                parts.append(self._buffer[:cut])
                self._buffer = self._buffer[cut:]
            read_enough = self._read_until_us is not None and self._read_until_us >= t_us
            if len(self._buffer) or self.exhausted or read_enough:
                break
            self._read_next()
        if len(parts) == 1:
            return parts[0]
        return EventArray.concatenate(parts, self.width, self.height)

    def _read_next(self) -> None:
        try:
            self._buffer, self._read_until_us = next(self._chunks)
        except StopIteration:
            self.exhausted = True


def live_stats(result, step_seconds, dropped_bins: int, session: dict | None = None) -> dict:
    """The `--stats` document: latency from a bin's completion to its flow, step time, bins, and
    the onnxruntime session setting that stepped them (`session`: live_sessions.session_report)."""
    lat = percentiles_ms(result.latencies_s) if result.latencies_s else None
    steps = percentiles_ms(step_seconds) if len(step_seconds) else None
    return {
        "latency_ms": None if lat is None else {
            "p50": lat["p50"], "p99": lat["p99"], "max": lat["max"],
            "max_per_second": max_per_second_ms(result.frame_t_us, result.latencies_s, result.t0_us)},
        "step_ms": None if steps is None else {"p50": steps["p50"], "p99": steps["p99"]},
        "bins_total": int(result.bins_stepped + dropped_bins),
        "dropped_bins": int(dropped_bins),
        "frames": int(result.frames),
        "tau_us": int(result.timing.tau_us),
        "realtime": bool(result.realtime),
        **({} if session is None else {"session": session}),
    }


def max_per_second_ms(frame_t_us, latencies_s, t0_us: int) -> list[float | None]:
    """The worst latency (ms) of each second of the recording (None: no frame in that second)."""
    if not len(frame_t_us):
        return []
    second = (np.asarray(frame_t_us, np.int64) - int(t0_us)) // 1_000_000
    second -= min(int(second.min()), 0)
    worst = np.full(int(second.max()) + 1, -np.inf)
    np.maximum.at(worst, second, np.asarray(latencies_s, np.float64) * 1e3)
    return [None if not np.isfinite(v) else float(v) for v in worst]


def latency_goal_ms(stats: dict) -> float | None:
    """The live mode's goal for the latency p99: 2τ + 3 × the step's p50."""
    if not stats.get("step_ms"):
        return None
    return 2 * stats["tau_us"] / 1e3 + 3 * stats["step_ms"]["p50"]


def stats_lines(stats: dict) -> list[str]:
    """`--profile`'s print-out of the live statistics."""
    lat, step = stats["latency_ms"], stats["step_ms"]
    out = [f"bins {stats['bins_total']} (dropped {stats['dropped_bins']} to stay live), "
           f"frames {stats['frames']}" + ("  [--realtime]" if stats["realtime"] else "")]
    if stats.get("session"):
        out.append(session_line(stats["session"]))
    if step:
        out.append(f"step p50 {step['p50']:.2f} ms, p99 {step['p99']:.2f} ms  (tau {stats['tau_us'] / 1e3:g} ms)")
    if lat:
        goal = latency_goal_ms(stats)
        per_s = " ".join("-" if v is None else f"{v:.0f}" for v in lat["max_per_second"])
        out.append(f"latency p50 {lat['p50']:.2f} ms, p99 {lat['p99']:.2f} ms, max {lat['max']:.2f} ms"
                   + ("" if goal is None else f"  (live goal p99 <= 2 tau + 3 x step p50 = {goal:.1f} ms)"))
        out.append(f"latency max per second of the recording (ms): {per_s}")
    return out


def session_line(session: dict) -> str:
    """`--profile`'s line on the session setting (live_sessions.session_report)."""
    line = f"onnxruntime session: {session['chosen']} ({session['policy']}"
    if session.get("calibration_ms"):
        line += "; calibration step p50 " + ", ".join(f"{k} {v:.1f} ms" for k, v in session["calibration_ms"].items())
        line += "; steps " + ", ".join(f"{k} {v}" for k, v in session["steps"].items())
        line += f"; {session['switches']} switches"
    return line + ")"


def write_stats(path, stats: dict) -> None:
    with atomic_output(path) as tmp:
        with open(tmp, "w") as f:
            json.dump(stats, f, indent=2)
            f.write("\n")
