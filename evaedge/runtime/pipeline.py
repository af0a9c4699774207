"""A recording through the runtime: chunked reading -> FlowStream -> flows.h5 (+ PNGs).

Memory is bounded by one read chunk and one frame, whatever the recording's length. The file is
written under a temporary name and renamed only when the whole recording went through, so a bad
recording never leaves a half-written flows.h5.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass, field
from time import perf_counter

import numpy as np

from evaedge.errors import EvaedgeError
from evaedge.events.source import skip_empty
from evaedge.io.flowio import open_flow_writer
from evaedge.runtime.live import EventFeed, ReplayClock
from evaedge.runtime.timing import StageTimer, timer_or_null
from evaedge.runtime.session import Runtime
from evaedge.runtime.stream import FlowFrame, FlowStream

READ_CHUNK_US = 50_000  # 50 ms per read: ~250k events at DSEC rates, a few MB
PACKET_US = 1_000  # pushed to the stream 1 ms at a time, like a camera's USB packets


@dataclass
class RunResult:
    t0_us: int
    t_end_us: int
    tau_us: int
    bins_per_window: int
    out_path: str | None
    sensor: tuple[int, int]
    model_input: tuple[int, int]
    frames: int = 0
    bins: int = 0
    windows: int = 0
    resets: int = 0
    wall_s: float = 0.0
    latencies_s: list[float] = field(default_factory=list)
    timer: StageTimer | None = None  # a NullTimer when the run was not profiled
    pngs: list[str] = field(default_factory=list)
    frame_t_us: list[int] = field(default_factory=list)  # t_us of each frame, beside latencies_s
    dropped_bins: int = 0  # --realtime: bins skipped to stay live
    realtime: bool = False
    stored: int = 0  # frames written (fewer than `frames` with store="final")
    video: str | None = None  # the --viz .mp4 / .gif written
    video_frames: int = 0


def recording_start_us(source) -> int:
    """Where windows start by default: `t_offset` for the DSEC layout, else the first event."""
    return int(getattr(source, "t_offset_us", source.t_start_us))


def run_attrs(runtime: Runtime, stream: FlowStream, source) -> dict:
    attrs = {f"model.{k}": v for k, v in runtime.contract.to_metadata().items()}
    attrs.update(tau_us=stream.tau_us, bins_per_window=stream.bins_per_window, model=os.fspath(runtime.path),
                 model_tau_us=runtime.contract.tau_us, events=os.fspath(source.path),
                 height=stream.height, width=stream.width)
    if stream.inputs.steps[0] is not stream.inputs.padding:
        attrs["rectify_map"] = os.fspath(stream.inputs.steps[0].rectifier.path)
    return attrs


def run_recording(runtime: Runtime, source, *, out_path=None, tau_us: int | None = None,
                  bins: int | None = None, start_us: int | None = None, end_us: int | None = None,
                  viz_dir=None, viz_all: bool = False, timer: StageTimer | None = None,
                  on_progress=None, chunk_us: int = READ_CHUNK_US,
                  packet_us: int = PACKET_US, rectifier=None, realtime: bool = False,
                  store: str = "all", dtype: str = "float32", viz_scale_px: float | None = None,
                  viz_arrow_step: int = 0, writer_thread: bool = True) -> RunResult:
    """Stream `source` (an EventSource) through `runtime`; write flows to `out_path` if given
    (flows.h5, or a ROS 2 bag for `.mcap`; `store`/`dtype`: see flowio.FlowWriter).
    `rectifier` (events.rectify.Rectifier): flows in DSEC's rectified frame. `realtime`: replay at
    the recording's own speed with the stream in live mode (runtime/live.py). `viz_dir`: a PNG
    folder, or a .mp4 / .gif video (flowvideo.py; `viz_scale_px`, `viz_arrow_step`).
    `writer_thread`: flows.h5 frames are deflated and written on a thread of their own (False:
    inside the loop, e.g. to compare)."""
    if source.num_events == 0:
        raise EvaedgeError(f"{source.path}: the recording has no events")
    t0 = recording_start_us(source) if start_us is None else int(start_us)
    end = source.t_end_us if end_us is None else int(end_us)
    timer = timer_or_null(timer)
    replay = ReplayClock(t0 - (tau_us or runtime.contract.tau_us), packet_us) if realtime else None
    stream = FlowStream(runtime, t0, source.height, source.width, tau_us, bins,
                        backwards="error", timer=timer, rectifier=rectifier, live=realtime,
                        clock=None if replay is None else replay.delivered_s)
    result = RunResult(t0_us=t0, t_end_us=end, tau_us=stream.tau_us, bins_per_window=stream.bins_per_window,
                       out_path=None if out_path is None else os.fspath(out_path),
                       sensor=(stream.height, stream.width),
                       model_input=stream.inputs.model_size, timer=timer,
                       realtime=realtime)
    writer = None if out_path is None else open_flow_writer(
        out_path, stream.height, stream.width, run_attrs(runtime, stream, source), store, dtype,
        threaded=writer_thread)
    viz = None
    try:
        viz = _viz_sink(viz_dir, viz_all, stream, result, viz_scale_px, viz_arrow_step)
        run = _Run(source, stream, result, writer, viz, viz_all, on_progress)
        if replay is None:
            _stream_all(run, chunk_us, packet_us)
        else:
            _stream_live(run, chunk_us, replay)
        if writer is not None:
            _close_writer(writer, result)
    except BaseException:
        for sink in (writer, viz):
            if sink is not None:
                sink.close(ok=False)
        raise
    if viz is not None:
        viz.close(ok=True)
        _viz_result(viz, result)
    return result


def _close_writer(writer, result: RunResult) -> None:
    """Close the flows file: its writer thread finishes the frames still queued (their time counts
    in the run's wall clock); the thread's time per frame goes to the "write thread" stage."""
    t0 = perf_counter()
    writer.close(ok=True)
    result.wall_s += perf_counter() - t0
    result.stored = writer.count
    for seconds in getattr(writer, "thread_s", ()):
        result.timer.add("write thread", seconds)


def _viz_sink(viz_dir, viz_all, stream, result, scale_px, arrow_step):
    from evaedge.io.flowvideo import FlowVideo, PngFrames, is_video

    if viz_dir is None:
        return None
    if not is_video(viz_dir):
        return PngFrames(viz_dir, scale_px)
    frame_us = stream.tau_us if viz_all else stream.window_us
    return FlowVideo(viz_dir, stream.height, stream.width, result.t0_us,
                     fps=min(50.0, 1e6 / frame_us), scale_px=scale_px, arrow_step=arrow_step)


def _viz_result(viz, result) -> None:
    if viz.needs_events:
        result.video, result.video_frames = viz.path, viz.count
    else:
        result.pngs = viz.paths


@dataclass(frozen=True)
class _Run:
    """What the streaming loops share: the recording, the stream, its result and where frames go."""

    source: object  # an EventSource
    stream: FlowStream
    result: RunResult
    writer: object | None  # flowio's writer, or None (no output file)
    viz: object | None  # flowvideo's PngFrames / FlowVideo, or None
    viz_all: bool  # every frame to viz, not only each window's final one
    on_progress: Callable | None  # on_progress(chunk_end_us=, result=, wall_s=) after each chunk

    def progress(self, t_us: int, t_begin: float) -> None:
        if self.on_progress is not None:
            self.on_progress(chunk_end_us=t_us, result=self.result, wall_s=perf_counter() - t_begin)


def _stream_all(run: _Run, chunk_us: int, packet_us: int) -> None:
    source, stream, result = run.source, run.stream, run.result
    t_begin = perf_counter()
    last_t = None
    # bin 0 (centred at t0) already sees events from t0 − τ
    for chunk, chunk_end_us in _timed_chunks(source, chunk_us, result.t0_us - stream.tau_us,
                                             result.t_end_us, result.timer):
        last_t = _check_order(source.path, chunk.t_us, last_t)
        for packet in _packets(chunk, packet_us):
            _emit(run, stream.push(packet.x, packet.y, packet.t_us, packet.p))
        run.progress(chunk_end_us, t_begin)
    _finish(run, t_begin)


def _stream_live(run: _Run, chunk_us: int, replay: ReplayClock) -> None:
    """As a camera delivers: at each return from the model, everything due by the wall clock."""
    source, stream, result = run.source, run.stream, run.result
    chunks = _ordered_chunks(source, _timed_chunks(source, chunk_us, replay.base_us,
                                                   result.t_end_us, result.timer))
    feed = EventFeed(chunks, source.width, source.height)
    t_begin = perf_counter()
    replay.start()
    delivered_us = replay.base_us
    while delivered_us < result.t_end_us:
        delivered_us = min(replay.wait_for_next_packet(delivered_us), result.t_end_us)
        events = feed.take_until(delivered_us)
        pushed_s = perf_counter()
        frames = stream.push(events.x, events.y, events.t_us, events.p) if len(events) else []
        if perf_counter() - pushed_s < stream.tau_us / 1e6:
            # (after a longer push, whatever was delivered meanwhile goes in first, next round: a
            # bin that advance_to would complete now is already stale, a poor start of a window)
            frames += stream.advance_to(delivered_us)
        _emit(run, frames)
        run.progress(delivered_us, t_begin)
    _finish(run, t_begin)


def _ordered_chunks(source, chunks):
    last_t = None
    for chunk, chunk_end_us in chunks:
        last_t = _check_order(source.path, chunk.t_us, last_t)
        yield chunk, chunk_end_us


def _finish(run: _Run, t_begin: float) -> None:
    source, stream, result = run.source, run.stream, run.result
    _emit(run, stream.flush())
    result.wall_s = perf_counter() - t_begin
    result.bins, result.resets = stream.bins_stepped, stream.resets
    result.dropped_bins = stream.dropped_bins
    if result.frames == 0:
        raise EvaedgeError(
            f"{source.path}: no flow frame: the events from the window start {result.t0_us} us "
            f"do not span two bins of {stream.tau_us} us")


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


def _check_order(path, t_us: np.ndarray, last_t: int | None) -> int | None:
    if t_us.size == 0:
        return last_t
    d = np.diff(t_us)
    if (last_t is not None and t_us[0] < last_t) or (d.size and d.min() < 0):
        raise EvaedgeError(f"{path}: event time goes backwards")
    return int(t_us[-1])


def _packets(chunk, packet_us: int):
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


def _emit(run: _Run, frames: list[FlowFrame]) -> None:
    result, writer, viz = run.result, run.writer, run.viz
    for frame in frames:
        result.frames += 1
        result.latencies_s.append(frame.latency_s)
        result.frame_t_us.append(frame.t_us)
        final = frame.bin_index == result.bins_per_window - 1
        result.windows += final
        if writer is not None:
            t = perf_counter()
            writer.append(frame.flow, frame.t_us, frame.window_start_us)
            result.timer.add("write", perf_counter() - t)
        if viz is not None and (final or run.viz_all):
            # the video's events panel: the window's events (a PNG folder ignores them)
            events = run.source.read(frame.window_start_us, frame.t_us + 1) \
                if viz.needs_events else None
            viz.add(frame, events)
