"""A live event stream through the runtime (`evaedge run dv://HOST:PORT`): whatever has arrived is
pushed into a FlowStream as soon as the model is free, until the stream ends, the caller stops it
(Ctrl-C, SIGTERM: `stop_on_signals`) or `duration_us` of stream time has gone by.

The stream is `events.dvstream.DvStream` or anything with its `poll()` / `wait()` / `ended`. With
`realtime=True` the FlowStream runs in live mode (live.py: drop to the newest bin when behind) and
the source keeps at most LIVE_BACKLOG_US of events waiting (`keep_recent`: a consumer slower than
the camera stays bounded in memory; where packets were cut, the stream starts a new segment, so
every frame still sees all the events of its window); without it every bin is stepped, however late. Latency is dated by `ArrivalClock`: a bin completed
when the sensor's time t_j + τ reached this machine, estimated from the earliest arrival seen.
However the run stops, the outputs are closed complete (renamed into place); a stream that fails
mid-way (a bad packet) ends the run the same way, and the result carries the error.
"""

from __future__ import annotations

import contextlib
import signal
from time import monotonic, perf_counter

from evaedge.errors import EvaedgeError
from evaedge.runtime.outputs import close_all, discarded_on_error
from evaedge.runtime.pipeline import FrameLog, RunResult, Delivery
from evaedge.runtime.stream import FlowStream, TimeOrderError
from evaedge.runtime.timing import StageTimer, timer_or_null
from evaedge.runtime.window import StepModel, WindowTiming, window_timing

POLL_S = 0.05  # longest wait for events before checking the stop conditions again
# --realtime: events waiting at the source beyond this are cut (bins that old can never be stepped
# in time; more than one step's worth, or every push would cut and restart the stream)
LIVE_BACKLOG_US = 1_000_000
QUIET_GRACE_S = 1.0  # --duration on a quiet sensor: wall time past the duration before stopping

# why a live run stopped (RunResult.stop_reason)
ENDED = "the stream ended (the server closed it)"
STOPPED = "stopped by {}"
DURATION = "--duration reached"


class ArrivalClock:
    """Sensor time -> the perf_counter time it reached us: the earliest arrival seen fixes the
    offset (a packet that waited in a queue arrives later than that, and its bins count as late)."""

    def __init__(self):
        self.offset_s: float | None = None

    def saw(self, t_last_us: int, arrival_s: float) -> None:
        offset = arrival_s - t_last_us / 1e6
        self.offset_s = offset if self.offset_s is None else min(self.offset_s, offset)

    def delivered_s(self, t_us: int) -> float:
        return self.offset_s + t_us / 1e6


class StopFlag:
    """Set by a signal handler (or by the caller); the loop checks it between pushes."""

    def __init__(self):
        self.reason = ""

    def set(self, reason: str) -> None:
        self.reason = reason

    def __bool__(self) -> bool:
        return bool(self.reason)


@contextlib.contextmanager
def stop_on_signals(flag: StopFlag):
    """Ctrl-C and SIGTERM set `flag` instead of killing the run (main thread only), so the
    outputs close complete; the handlers before are restored after."""
    names = {signal.SIGINT: "Ctrl-C", signal.SIGTERM: "SIGTERM"}
    before = {s: signal.signal(s, lambda sig, _frame: flag.set(STOPPED.format(names[sig])))
              for s in names}
    try:
        yield flag
    finally:
        for sig, handler in before.items():
            signal.signal(sig, handler)


def run_stream(runtime: StepModel, source, outputs=(), *, timing: WindowTiming | None = None,
               realtime: bool = False, duration_us: int | None = None, stop=None,
               rectifier=None, timer: StageTimer | None = None, on_progress=None,
               backlog_us: int = LIVE_BACKLOG_US) -> RunResult:
    """Stream the live `source` through `runtime` into `outputs` (closed here, complete) until it
    ends, `stop` turns true (a StopFlag, or anything with a truth value) or `duration_us` of
    stream time has passed. RunResult.stop_reason says which; .error holds a stream failure.
    `backlog_us`: with realtime, the events the source keeps waiting (module notes)."""
    outputs, timing = list(outputs), timing or window_timing(runtime.contract)
    timer = timer_or_null(timer)
    with discarded_on_error(outputs):  # a failure before the stream starts leaves nothing
        clock = ArrivalClock()
        stream = FlowStream(runtime, None, source.height, source.width, timing.tau_us,
                            timing.bins_per_window, backwards="error", timer=timer,
                            rectifier=rectifier, live=realtime, clock=clock.delivered_s)
        log = FrameLog(timing.bins_per_window)
        delivery = Delivery([log, *outputs], on_progress)

    if realtime and hasattr(source, "keep_recent"):
        source.keep_recent(max(backlog_us, 2 * timing.window_us))

    def push(events) -> None:
        clock.saw(int(events.t_us[-1]), perf_counter())
        if getattr(source, "take_gap", lambda: False)():
            delivery.deliver(stream.flush())  # events were cut at the source: a new segment
        try:
            delivery.deliver(stream.push(events.x, events.y, events.t_us, events.p))
        except TimeOrderError as exc:
            raise EvaedgeError(f"{source.path}: {exc}") from None
        delivery.progress(int(events.t_us[-1]))

    loop = StreamLoop(source, push, duration_us, stop)
    with discarded_on_error(outputs):  # only a bug gets here: every stream failure is caught
        reason, error = loop.run()
        delivery.deliver(stream.flush())  # the bins before a bad packet still count
        close_all(outputs, ok=True)
    return RunResult(t0_us=loop.t0_us or 0, timing=timing, sensor=(stream.height, stream.width),
                     model_input=stream.inputs.model_size, frame_t_us=log.t_us,
                     latencies_s=log.latencies_s, windows=log.windows,
                     bins_stepped=stream.bins_stepped, dropped_bins=stream.dropped_bins,
                     resets=max(stream.resets, 1), wall_s=delivery.wall_s(), realtime=realtime,
                     stop_reason=reason, error=error,
                     dropped_events=getattr(source, "dropped_events", 0))


def record_stream(source, sink, duration_us: int | None = None, stop=None,
                  on_progress=None) -> tuple[str, str | None]:
    """Every arrival of the live `source` into `sink(events)` (a writer's append) until it ends,
    `stop` or `duration_us`; returns (why it stopped, the stream's error or None)."""
    def consume(events) -> None:
        sink(events)
        if on_progress is not None:
            on_progress(int(events.t_us[-1]))

    return StreamLoop(source, consume, duration_us, stop).run()


class StreamLoop:
    """Arrivals of a live source into `consume(events)` until the stream ends, `stop` turns true
    or `duration_us` of stream time from the first event has passed (the events beyond it are
    cut). run() returns (why it stopped, the stream's error or None): a bad packet or a consume
    that raises EvaedgeError ends the loop like the end of the stream."""

    def __init__(self, source, consume, duration_us: int | None, stop=None):
        self.source, self.consume, self.duration_us = source, consume, duration_us
        self.stop = stop if stop is not None else StopFlag()
        self.t0_us: int | None = None
        self._first_arrival = 0.0

    def run(self) -> tuple[str, str | None]:
        try:
            return self._loop(), None
        except EvaedgeError as exc:
            return f"the stream failed: {exc}", str(exc)

    def _loop(self) -> str:
        while not self.stop:
            events = self.source.wait(POLL_S)
            if len(events):
                if self._take(events):
                    return DURATION
            elif self.source.ended:
                return ENDED
            elif self._quiet_too_long():
                return DURATION
        return self.stop.reason if isinstance(self.stop, StopFlag) else STOPPED.format("the caller")

    def _take(self, events) -> bool:
        """One arrival into consume; True when it reached the duration."""
        if self.t0_us is None:
            self.t0_us, self._first_arrival = int(events.t_us[0]), monotonic()
        done = False
        if self.duration_us is not None and events.t_us[-1] >= self.t0_us + self.duration_us:
            events, done = events.time_slice(events.t_us[0], self.t0_us + self.duration_us), True
        if len(events):
            self.consume(events)
        return done

    def _quiet_too_long(self) -> bool:
        """A quiet sensor still stops: with nothing arriving, --duration counts wall time from
        the first event (never while events are still coming: a model that is behind catches up)."""
        return (self.duration_us is not None and self.t0_us is not None
                and monotonic() - self._first_arrival >= self.duration_us / 1e6 + QUIET_GRACE_S)
