"""A recording through the runtime: chunked reading -> FlowStream -> outputs (runtime/outputs.py).

Memory is bounded by one read chunk and one frame, whatever the recording's length. The outputs
write under temporary names and are renamed only when the whole recording went through, so a bad
recording never leaves a half-written flows.h5. Time order is the stream's to check
(backwards="error"): its error names the recording.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from time import perf_counter

import numpy as np

from evaedge.errors import EvaedgeError
from evaedge.events.array import EventArray
from evaedge.events.source import skip_empty
from evaedge.runtime.live import EventFeed, ReplayClock
from evaedge.runtime.outputs import close_all, discarded_on_error
from evaedge.runtime.stream import FlowStream, TimeOrderError
from evaedge.runtime.timing import StageTimer, timer_or_null
from evaedge.runtime.window import FlowFrame, StepModel, WindowTiming, window_timing

READ_CHUNK_US = 50_000  # 50 ms per read: ~250k events at DSEC rates, a few MB
PACKET_US = 1_000  # pushed to the stream 1 ms at a time, like a camera's USB packets

Progress = Callable[[int, float], None]  # (stream time reached in µs, wall seconds so far)


@dataclass(frozen=True)
class RunResult:
    """What a run did: where its windows started, its τ and window, the frames it gave (their
    times and latencies), the bins it stepped and dropped, and its wall time."""

    t0_us: int
    timing: WindowTiming
    sensor: tuple[int, int]
    model_input: tuple[int, int]
    frame_t_us: list[int]
    latencies_s: list[float]  # of each frame: from its bin's completion to its flow
    windows: int  # frames that ended a window
    bins_stepped: int
    dropped_bins: int  # --realtime: bins skipped to stay live
    resets: int  # segments: 1, and one more after each time jump
    wall_s: float
    realtime: bool
    stop_reason: str = ""  # a live stream (live_run.py): why it stopped
    error: str | None = None  # a live stream that failed mid-way: the error (the output is kept)
    dropped_events: int = 0  # a live stream with realtime: events cut at the source to stay live

    @property
    def frames(self) -> int:
        return len(self.frame_t_us)


class FrameLog:
    """The run's own output: every frame's time and latency, and how many ended a window."""

    def __init__(self, bins_per_window: int):
        self.final_index = bins_per_window - 1
        self.t_us: list[int] = []
        self.latencies_s: list[float] = []
        self.windows = 0

    def add(self, frame: FlowFrame) -> None:
        self.t_us.append(frame.t_us)
        self.latencies_s.append(frame.latency_s)
        self.windows += frame.bin_index == self.final_index


def recording_start_us(source) -> int:
    """Where windows start by default: `t_offset` for the DSEC layout, else the first event."""
    return int(getattr(source, "t_offset_us", source.t_start_us))


def run_recording(runtime: StepModel, source, outputs=(), *, timing: WindowTiming | None = None,
                  start_us: int | None = None, end_us: int | None = None, rectifier=None,
                  realtime: bool = False, timer: StageTimer | None = None,
                  on_progress: Progress | None = None, chunk_us: int = READ_CHUNK_US) -> RunResult:
    """Stream `source` (an EventSource) through `runtime` into `outputs` (outputs.py; closed
    here: ok only when the whole recording went through). `timing`: τ and bins per window
    (default: the model's); `start_us`, `end_us`: the first window's start (default:
    recording_start_us) and where to stop; `rectifier` (events.rectify.Rectifier): flows in DSEC's
    rectified frame; `realtime`: replay at the recording's own speed with the stream in live mode
    (runtime/live.py); `on_progress(t_us, wall_s)` after each read chunk (each delivery, live)."""
    outputs, timing = list(outputs), timing or window_timing(runtime.contract)
    timer = timer_or_null(timer)
    with discarded_on_error(outputs):
        if source.num_events == 0:
            raise EvaedgeError(f"{source.path}: the recording has no events")
        t0 = recording_start_us(source) if start_us is None else int(start_us)
        end = source.t_end_us if end_us is None else int(end_us)
        replay = ReplayClock(t0 - timing.tau_us, PACKET_US) if realtime else None
        stream = FlowStream(runtime, t0, source.height, source.width, timing.tau_us,
                            timing.bins_per_window, backwards="error", timer=timer,
                            rectifier=rectifier, live=realtime,
                            clock=None if replay is None else replay.delivered_s)
        log = FrameLog(timing.bins_per_window)
        delivery = Delivery([log, *outputs], on_progress)
        # bin 0 (centred at t0) already sees events from t0 − τ
        chunks = _timed_chunks(source, chunk_us, t0 - timing.tau_us, end, timer)
        _push_all(stream, source, chunks, replay, end, delivery)
        if not log.t_us:
            raise EvaedgeError(f"{source.path}: no flow frame: the events from the window start "
                               f"{t0} us do not span two bins of {timing.tau_us} us")
        close_all(outputs, ok=True)  # a writer thread finishes its queue: part of the run's time
        return RunResult(t0_us=t0, timing=timing, sensor=(stream.height, stream.width),
                         model_input=stream.inputs.model_size, frame_t_us=log.t_us,
                         latencies_s=log.latencies_s, windows=log.windows,
                         bins_stepped=stream.bins_stepped, dropped_bins=stream.dropped_bins,
                         resets=stream.resets, wall_s=delivery.wall_s(), realtime=realtime)


class Delivery:
    """Where the streaming loops put what they get: frames to the log and every output, the stream
    time reached to the caller's on_progress; the run's wall clock starts here."""

    def __init__(self, sinks: list, on_progress: Progress | None):
        self.sinks, self.on_progress = sinks, on_progress
        self.t_begin = perf_counter()

    def wall_s(self) -> float:
        return perf_counter() - self.t_begin

    def deliver(self, frames: list[FlowFrame]) -> None:
        for frame in frames:
            for sink in self.sinks:
                sink.add(frame)

    def progress(self, t_us: int) -> None:
        if self.on_progress is not None:
            self.on_progress(t_us, self.wall_s())


def _push_all(stream: FlowStream, source, chunks, replay: ReplayClock | None, end_us: int,
              delivery: Delivery) -> None:
    """Every chunk into the stream, as fast as the model goes or (with `replay`) as a camera
    delivers, then the stream's flush; a time-order error names the recording."""
    try:
        if replay is None:
            _push_in_packets(stream, chunks, delivery)
        else:
            _push_live(stream, EventFeed(chunks, source.width, source.height), replay, end_us,
                       delivery)
        delivery.deliver(stream.flush())
    except TimeOrderError as exc:
        raise EvaedgeError(f"{source.path}: {exc}") from None


def _push_in_packets(stream: FlowStream, chunks, delivery: Delivery) -> None:
    """As fast as the model goes: each read chunk pushed in packets."""
    for chunk, chunk_end_us in chunks:
        for packet in _packets(chunk, PACKET_US):
            delivery.deliver(stream.push(packet.x, packet.y, packet.t_us, packet.p))
        delivery.progress(chunk_end_us)


def _push_live(stream: FlowStream, feed: EventFeed, replay: ReplayClock, end_us: int,
               delivery: Delivery) -> None:
    """As a camera delivers: at each return from the model, everything due by the wall clock."""
    replay.start()
    delivered_us = replay.base_us
    while delivered_us < end_us:
        delivered_us = min(replay.wait_for_next_packet(delivered_us), end_us)
        events = feed.take_until(delivered_us)
        pushed_s = perf_counter()
        frames = stream.push(events.x, events.y, events.t_us, events.p) if len(events) else []
        if perf_counter() - pushed_s < stream.tau_us / 1e6:
            # (after a longer push, whatever was delivered meanwhile goes in first, next round: a
            # bin that advance_to would complete now is already stale, a poor start of a window)
            frames += stream.advance_to(delivered_us)
        delivery.deliver(frames)
        delivery.progress(delivered_us)


def _timed_chunks(source, chunk_us, start_us, end_us, timer):
    timer, t = timer_or_null(timer), start_us
    while t < end_us:
        t_read = perf_counter()
        t1 = min(t + chunk_us, end_us)
        try:
            chunk = source.read(t, t1)
        except EvaedgeError:
            raise
        except (OSError, RuntimeError, ValueError, KeyError) as exc:
            raise EvaedgeError(f"{source.path}: cannot read events at {t} us, truncated or corrupt "
                               f"({exc})") from None
        timer.add("read", perf_counter() - t_read)
        yield chunk, t1
        # jump over empty time (one event years later costs one read; the stream resets there)
        t = t1 if len(chunk) else skip_empty(source, t1, chunk_us, end_us)


def _packets(chunk: EventArray, packet_us: int) -> Iterator[EventArray]:
    """Slices of ≤ packet_us of events (one searchsorted over the chunk)."""
    n = len(chunk)
    if n == 0:
        return
    t = chunk.t_us
    edges = np.arange(int(t[0]) - int(t[0]) % packet_us + packet_us, int(t[-1]) + 1, packet_us)
    cuts = [0] + np.searchsorted(t, edges, side="left").tolist() + [n]
    for lo, hi in zip(cuts[:-1], cuts[1:]):
        if hi > lo:
            yield chunk[lo:hi]
