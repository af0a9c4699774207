"""Where a run's frames go (pipeline.run_recording): a flows file, a video or a PNG folder.

An output has `add(frame)` (a window.FlowFrame) and `close(ok)`. The caller makes the outputs and
hands them to run_recording, which adds every frame and closes each output once: ok only when the
whole recording went through, so that their files (written under temporary names) are renamed
into place only then. `close` may be called again: it does nothing the second time.
"""

from __future__ import annotations

import contextlib
import os
from dataclasses import replace
from time import perf_counter

import numpy as np

from evaedge.io.flowio import open_flow_writer
from evaedge.io.flowvideo import FlowVideo, PngFrames, is_video
from evaedge.runtime.timing import timer_or_null
from evaedge.runtime.window import FlowFrame, StepModel, WindowTiming, window_timing
from evaedge.units import format_duration

MAX_VIDEO_FPS = 50.0


class FlowsFileOutput:
    """Frames into a flows file (flowio.FlowWriter, or flowbag.FlowBagWriter for .mcap), each
    append timed as the "write" stage; at close, the writer thread's time per frame goes to the
    "write thread" stage."""

    def __init__(self, writer, timer=None):
        self.writer, self.timer = writer, timer_or_null(timer)
        self.path = writer.path

    @property
    def stored(self) -> int:
        """Frames written (fewer than added with store="final")."""
        return self.writer.count

    def add(self, frame: FlowFrame) -> None:
        t = perf_counter()
        self.writer.append(frame.flow, frame.t_us, frame.window_start_us)
        self.timer.add("write", perf_counter() - t)

    def close(self, ok: bool = True) -> None:
        """The writer thread first finishes the frames still queued."""
        self.writer.close(ok=ok)
        for seconds in getattr(self.writer, "thread_s", ()):
            self.timer.add("write thread", seconds)
        self.timer = timer_or_null(None)  # a second close records nothing


class VizOutput:
    """Frames into a `--viz` sink (flowvideo.FlowVideo or PngFrames) with the events of each
    frame's window, read from `source`: each window's final frame, or every frame. A recording too
    short for one window gets its last anytime frame instead, with a note (`note` says so too)."""

    def __init__(self, sink, source, timing: WindowTiming, every_frame: bool = False):
        self.sink, self.source, self.timing = sink, source, timing
        self.final_index, self.every_frame = timing.bins_per_window - 1, every_frame
        self.note = ""
        self._anytime: FlowFrame | None = None  # the last frame, while no window has ended

    @property
    def is_video(self) -> bool:
        return isinstance(self.sink, FlowVideo)

    @property
    def paths(self) -> list[str]:
        """The video, or the PNGs written."""
        return self.sink.paths

    @property
    def count(self) -> int:
        """Frames the sink took."""
        return self.sink.count

    @property
    def scale_px(self) -> float | None:
        """The colour scale (known once closed, when it comes from the frames)."""
        return self.sink.scale_px

    @property
    def scale_given(self) -> bool:
        return self.sink.scale_given

    @property
    def motion_px(self) -> float | None:
        """flowvideo.SCALE_PERCENTILE of |flow| at the events of the frames drawn."""
        return self.sink.motion_px

    def add(self, frame: FlowFrame) -> None:
        if not (self.every_frame or frame.bin_index == self.final_index):
            if self.sink.count == 0:
                self._anytime = replace(frame, flow=np.array(frame.flow))  # the stream may reuse it
            return
        self._anytime = None
        self._draw(frame)

    def close(self, ok: bool = True) -> None:
        if ok and self.sink.count == 0 and self._anytime is not None:
            frame, self._anytime = self._anytime, None
            self.note = (f"the recording is shorter than one window "
                         f"({format_duration(self.timing.window_us)}): its last anytime frame, bin "
                         f"{frame.bin_index} of {self.final_index}")
            self._draw(frame, self.note)
        self.sink.close(ok=ok)

    def _draw(self, frame: FlowFrame, note: str = "") -> None:
        events = self.source.read(frame.window_start_us, frame.t_us + 1)
        self.sink.add(frame, events, note)


def flows_output(path, runtime: StepModel, source, timing: WindowTiming | None = None, *,
                 rectifier=None, timer=None, store: str = "all", dtype: str = "float32",
                 threaded: bool = True) -> FlowsFileOutput:
    """A flows.h5 (or .mcap) at `path` for a run of `runtime` over `source` (an EventSource) at
    `timing` (default: the model's); `store`, `dtype`, `threaded`: see flowio.FlowWriter."""
    attrs = run_attrs(runtime, source, timing or window_timing(runtime.contract), rectifier)
    writer = open_flow_writer(path, source.height, source.width, attrs, store, dtype,
                              threaded=threaded)
    return FlowsFileOutput(writer, timer)


def viz_output(path, source, timing: WindowTiming, t0_us: int | None, *, every_frame: bool = False,
               scale_px: float | None = None, arrow_step: int = 0, dense: bool = False) -> VizOutput:
    """A .mp4 / .gif video (flowvideo.FlowVideo: `scale_px`, `arrow_step`, `dense`) or else a PNG
    folder at `path`, of each window's final frame (or every frame) of a run starting at `t0_us`
    (None: at its first window, for a live stream)."""
    if is_video(path):
        frame_us = timing.tau_us if every_frame else timing.window_us
        sink = FlowVideo(path, source.height, source.width, t0_us,
                         fps=min(MAX_VIDEO_FPS, 1e6 / frame_us), scale_px=scale_px,
                         arrow_step=arrow_step, dense=dense)
    else:
        sink = PngFrames(path, source.height, source.width, scale_px, dense=dense)
    return VizOutput(sink, source, timing, every_frame)


def run_attrs(runtime: StepModel, source, timing: WindowTiming, rectifier=None) -> dict:
    """The attributes of a run's flows file: the model's contract, the run's τ and window, the
    sensor and where the events (and the rectify map) came from."""
    attrs = {f"model.{k}": v for k, v in runtime.contract.to_metadata().items()}
    attrs.update(tau_us=timing.tau_us, bins_per_window=timing.bins_per_window,
                 model=os.fspath(runtime.path), model_tau_us=runtime.contract.tau_us,
                 events=os.fspath(source.path), height=source.height, width=source.width)
    if rectifier is not None:
        attrs["rectify_map"] = os.fspath(rectifier.path)
    return attrs


def close_all(outputs, ok: bool) -> None:
    """Close every output; with ok=False none may stop the others from discarding."""
    for output in outputs:
        if ok:
            output.close(ok=True)
            continue
        try:
            output.close(ok=False)
        except Exception:  # already failing: the first error is the one to report
            pass


@contextlib.contextmanager
def discarded_on_error(outputs):
    """Every output closed with ok=False (its file discarded) if the block raises."""
    try:
        yield
    except BaseException:
        close_all(outputs, ok=False)
        raise
