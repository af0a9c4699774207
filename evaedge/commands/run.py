"""`evaedge run`: stream a recording bin by bin through a step model, write flows.h5 (+ PNGs)."""

from __future__ import annotations

import contextlib
from enum import Enum
from pathlib import Path
from typing import Annotated, Optional

import typer

from evaedge.errors import EvaedgeError
from evaedge.fileio import check_output, check_output_dir
from evaedge.units import format_duration
from evaedge.commands._common import SensorOption, SizeOption, SpinOption, TopicOption, duration_us, open_recording, pixels
from evaedge.commands._progress import progress_bar


# the option behind each argument of runtime.window.window_timing
TIMING_OPTIONS = {"tau_us": "--tau", "bins_per_window": "--bins", "window_us": "--window"}


class Store(str, Enum):  # flowio.STORE_MODES
    all = "all"
    final = "final"


class FlowDtype(str, Enum):  # flowio.FLOW_DTYPES
    float32 = "float32"
    float16 = "float16"


def run(
    events: Annotated[str, typer.Argument(
        help="Event recording (DSEC-layout .h5 or any supported format), or a live stream dv://HOST:PORT (a DV "
             "server's events; needs the live extra, docs/live.md).")],
    model: Annotated[Optional[Path], typer.Option(
        "--model", "-m",
        help="Step model: an .onnx path or an embedded model by name (edge, default; see `evaedge models`); "
             "default: the embedded default.")] = None,
    tau_us: Annotated[Optional[int], typer.Option(
        "--tau", parser=duration_us, metavar="DURATION",
        help="Bin spacing τ, e.g. 5ms (default: the model's; another τ is allowed and reported).")] = None,
    bins: Annotated[Optional[int], typer.Option(
        "--bins", min=2, help="Bins per window N (default: the model's).")] = None,
    window_us: Annotated[Optional[int], typer.Option(
        "--window", parser=duration_us, metavar="DURATION",
        help="Window length (N−1)·τ instead of --bins, e.g. 100ms.")] = None,
    start_us: Annotated[Optional[int], typer.Option(
        "--start-us", help="Start of the first window, absolute µs (default: the recording's start).")] = None,
    out: Annotated[Optional[Path], typer.Option(
        "--out", "-o",
        help="Output flows file: .h5, or .mcap for a ROS 2 bag (default: NAME.flows.h5 in the current folder, "
             "NAME from EVENTS).")] = None,
    force: Annotated[bool, typer.Option("--force", help="Replace an existing output file.")] = False,
    viz: Annotated[Optional[Path], typer.Option(
        "--viz",
        help="A flow video (out.mp4 / out.gif: events | flow colour | colour key; needs the video extra: "
             "pip install '.[video]') or a folder for flow-colour PNGs, of each window's final flow. One "
             "colour scale for all frames; flow under 0.1 px is white; pale where the window has no events.")]
    = None,
    viz_all: Annotated[bool, typer.Option(
        "--viz-all", help="With --viz: a picture for every frame (every bin), not only window ends.")] = False,
    profile: Annotated[bool, typer.Option(
        "--profile", help="Print per-stage latency, throughput and MAC rate.")] = False,
    rectify_map: Annotated[Optional[Path], typer.Option(
        "--rectify-map",
        help="DSEC rectify_map.h5: bin at the distorted pixel, resample into the rectified frame (flows line "
             "up with DSEC's rectified ground truth).")] = None,
    threads: Annotated[Optional[int], typer.Option(
        "--threads", min=1,
        help="onnxruntime intra-op threads (default: physical cores; with --realtime and neither --threads nor "
             "--spin, the live session policy picks threads and spin as it runs: docs/live.md).")] = None,
    spin: SpinOption = None,
    realtime: Annotated[bool, typer.Option(
        "--realtime",
        help="Replay the recording at its own speed, as a camera delivers events, and stay live: when a step "
             "is slower than τ, drop to the newest bin and start a new window there (see docs/live.md).")] = False,
    stats: Annotated[Optional[Path], typer.Option(
        "--stats", metavar="S.json",
        help="Write latency_ms {p50, p99, max, max_per_second}, step_ms {p50, p99}, bins_total, dropped_bins "
             "as JSON.")] = None,
    viz_scale: Annotated[Optional[float], typer.Option(
        "--viz-scale", parser=pixels, metavar="PX",
        help="With --viz: the displacement at full colour, the same in every frame, e.g. 5px (default: the "
             "99th percentile of |flow| at the events over all frames, at least 1 px).")] = None,
    viz_arrows: Annotated[int, typer.Option(
        "--viz-arrows", min=0, metavar="PX",
        help="With a --viz video: a flow arrow every PX pixels, scaled so that sub-pixel flow shows (the key "
             "gives the factor; 0: none).")] = 0,
    viz_dense: Annotated[bool, typer.Option(
        "--viz-dense", help="With --viz: the flow at full colour everywhere, also where the window has no "
                            "events (there the network extrapolates; drawn pale by default).")] = False,
    topic: TopicOption = None,
    size: SizeOption = None,
    sensor: SensorOption = None,
    duration: Annotated[Optional[int], typer.Option(
        "--duration", parser=duration_us, metavar="DURATION",
        help="Stop after this much event time from the first window's start, e.g. 30s (a live stream whose "
             "sensor goes quiet: after as much wall time from its first event).")] = None,
    wait: Annotated[Optional[int], typer.Option(
        "--wait", parser=duration_us, metavar="DURATION",
        help="dv://: keep trying to connect for this long, e.g. 10s (default: fail at once).")] = None,
    store: Annotated[Store, typer.Option(
        "--store",
        help="Frames kept in the output: all (every bin) or final (each window's last bin only).")] = Store.all,
    dtype: Annotated[FlowDtype, typer.Option(
        "--dtype",
        help="flows.h5 flow precision (float16 halves the file; ~1e-3 relative error).")] = FlowDtype.float32,
) -> None:
    """Stream EVENTS through the model every τ and write the flows (displacement from each window's
    start to each bin centre) to flows.h5. A live stream runs until it ends, Ctrl-C, SIGTERM or
    --duration; the flows so far are kept whatever stops it."""
    # lazy: the readers and the runtime (numpy, h5py, onnxruntime) load when the command runs, not at
    # every CLI start
    from evaedge.events.dvstream import is_stream_url
    from evaedge.events.rectify import Rectifier
    from evaedge.io.flowvideo import is_video
    from evaedge.runtime import resolve_model_path
    from evaedge.runtime.live_run import StopFlag, run_stream, stop_on_signals
    from evaedge.runtime.live_sessions import open_step_model
    from evaedge.runtime.outputs import discarded_on_error, flows_output, viz_output
    from evaedge.runtime.pipeline import recording_start_us, run_recording
    from evaedge.runtime.profile import StageTimer
    from evaedge.runtime.window import WindowTimingError, window_timing

    live = is_stream_url(events)
    if live and start_us is not None:
        raise typer.BadParameter("a live stream starts at its first event", param_hint="--start-us")
    inputs = [None if live else Path(events), model, rectify_map]
    out = check_output(out or default_flows_path(events), inputs, force)
    if viz is not None and is_video(viz):
        check_output(viz, [*inputs, out], force)
    elif viz is not None:
        check_output_dir(viz, inputs=inputs[:1] if not live else [])
    timer = StageTimer() if profile or stats is not None else None
    # a live stream connects once the model is loaded (what comes meanwhile would be late); a
    # recording opens first: its errors name the user's file
    runtime = open_step_model(resolve_model_path(model), threads=threads, spin=spin,
                              live=realtime) if live else None
    with open_recording(events, topic=topic, size=size, wait_us=wait, sensor=sensor) as source, \
            stop_on_signals(StopFlag()) as stop:
        rectifier = None if rectify_map is None else Rectifier(rectify_map)
        runtime = runtime or open_step_model(resolve_model_path(model), threads=threads, spin=spin,
                                             live=realtime)
        try:
            timing = window_timing(runtime.contract, tau_us, bins, window_us)
        except WindowTimingError as exc:
            raise typer.BadParameter(str(exc), param_hint=TIMING_OPTIONS[exc.option]) from None
        t0 = None if live else recording_start_us(source) if start_us is None else start_us
        flows = flows_output(out, runtime, source, timing, rectifier=rectifier, timer=timer,
                             store=store.value, dtype=dtype.value)
        with discarded_on_error([flows]):  # a video that cannot start leaves no flows file behind
            pictures = None if viz is None else viz_output(viz, source, timing, t0, every_frame=viz_all,
                                                           scale_px=viz_scale, arrow_step=viz_arrows,
                                                           dense=viz_dense)
        outputs = [flows] if pictures is None else [flows, pictures]
        with _progress(source, t0, duration) as on_progress:
            if live:
                result = run_stream(runtime, source, outputs, timing=timing, realtime=realtime,
                                    duration_us=duration, stop=stop, rectifier=rectifier, timer=timer,
                                    on_progress=on_progress)
            else:
                end = None if duration is None else t0 + duration
                result = run_recording(runtime, source, outputs, timing=timing, start_us=t0, end_us=end,
                                       timer=timer, on_progress=on_progress, rectifier=rectifier,
                                       realtime=realtime)
    for line in summary_lines(runtime, result, events, flows, pictures):
        typer.echo(line)
    if timer is not None:
        _timing_report(runtime, timer, result, timing, stats, profile)
    if result.error:
        raise EvaedgeError(f"{result.error} (the flows before it are kept in {flows.path})")


def _timing_report(runtime, timer, result, timing, stats: Path | None, profile: bool) -> None:
    """--stats: the live figures to a JSON file; --profile: the stage table and live lines."""
    # lazy: the runtime (onnxruntime) loads when the command runs, not at every CLI start
    from evaedge.runtime.live import live_stats, stats_lines, write_stats
    from evaedge.runtime.live_sessions import session_report
    from evaedge.runtime.profile import make_report

    live = live_stats(result, timer.samples.get("inference", []), result.dropped_bins, session_report(runtime))
    if stats is not None:
        write_stats(stats, live)
        typer.echo(f"wrote {stats}")
    if profile:
        h, w = result.model_input
        report = make_report(runtime, timer, height=h, width=w, tau_us=timing.tau_us,
                             latencies_s=result.latencies_s, wall_s=result.wall_s, bins=result.bins_stepped)
        for line in report.lines() + stats_lines(live):
            typer.echo(line)


def default_flows_path(events: str) -> Path:
    """rec.raw -> rec.flows.h5 (in the current folder: the recording's may be read-only);
    dv://127.0.0.1:7777 -> dv-127.0.0.1-7777.flows.h5."""
    if str(events).startswith("dv://"):
        return Path("dv-" + str(events)[5:].strip("/").replace(":", "-").strip("[]") + ".flows.h5")
    return Path(Path(events).stem + ".flows.h5")


def summary_lines(runtime, result, events, flows, pictures=None) -> list[str]:
    """What `run` prints: the sensor and window, the frames written to `flows` (an
    outputs.FlowsFileOutput) and the real-time factor, and what `pictures` (the --viz
    outputs.VizOutput) made."""
    from evaedge.runtime.live_sessions import LiveSessions  # lazy, as in run

    c = runtime.contract
    tau, bins = result.timing.tau_us, result.timing.bins_per_window
    h, w = result.sensor
    mh, mw = result.model_input
    size = f"{w}x{h}" + ("" if (mh, mw) == (h, w) else f" (padded to {mw}x{mh} for the model)")
    lines = [f"{events}: {size}, window start {result.t0_us} us"]
    tau_note = "" if tau == c.tau_us else \
        f" (model trained with τ = {format_duration(c.tau_us)}: running at another τ)"
    lines.append(f"τ = {format_duration(tau)}{tau_note}, {bins} bins per "
                 f"window ({format_duration(result.timing.window_us)})")
    total_bins = result.bins_stepped + result.dropped_bins  # a live run steps some, drops the rest
    covered_s = total_bins * tau / 1e6
    rtf = covered_s / result.wall_s if result.wall_s else 0.0
    lines.append(f"wrote {flows.path}: {result.frames} frames, {result.windows} full windows, "
                 f"{covered_s:.2f} s of events in {result.wall_s:.2f} s (real-time factor {rtf:.2f}x)"
                 + (f", live: {result.dropped_bins} of {total_bins} bins dropped (steps slower than τ)"
                    if result.dropped_bins else "")
                 + (f", {result.resets - 1} time-jump resets" if result.resets > 1 else "")
                 + (f"; {flows.stored} stored (window-final)" if flows.stored != result.frames else ""))
    if result.stop_reason:
        lines.append(f"live stream: {result.stop_reason}"
                     + (f"; {result.dropped_events} events dropped on arrival (more than 1 s behind)"
                        if result.dropped_events else "")
                     + ("" if result.frames else "; no flow frame came (fewer than two bins of events)"))
    if result.dropped_bins and not runtime.spin and not isinstance(runtime, LiveSessions):
        lines.append("hint: on a machine that runs nothing else, --spin (busy-waiting onnxruntime threads) "
                     "steps faster and drops fewer bins (docs/live.md)")
    if pictures is not None:
        lines += picture_lines(pictures)
    return lines


def picture_lines(pictures) -> list[str]:
    """What `--viz` made (an outputs.VizOutput): the file or PNGs, the colour scale and where it
    came from, and notes: a still scene, a recording too short for a window, few frames."""
    from evaedge.io.flowvideo import STILL_PX, SCALE_PERCENTILE  # lazy, as the runtime above

    if not pictures.count:
        return []
    made = (f"wrote {pictures.paths[0]}: {pictures.count} video frames" if pictures.is_video else
            f"wrote {len(pictures.paths)} PNGs to {Path(pictures.paths[0]).parent}")
    motion = pictures.motion_px
    source = "--viz-scale" if pictures.scale_given else \
        f"{SCALE_PERCENTILE:g}th percentile of |flow| at the events: {motion:.3g} px"
    lines = [f"{made}, colour scale r = {pictures.scale_px:.3g} px ({source})"]
    if motion is not None and motion < STILL_PX:
        lines.append(f"note: the model saw almost no motion: {SCALE_PERCENTILE:g} % of its flow at the "
                     f"events is under {STILL_PX:g} px, drawn white (no motion)")
    if pictures.note:
        lines.append(f"note: {pictures.note}")
    elif pictures.count < 5 and not pictures.every_frame:
        lines.append(f"hint: one picture per window ({format_duration(pictures.timing.window_us)}); "
                     f"--viz-all draws one per bin ({format_duration(pictures.timing.tau_us)})")
    return lines


@contextlib.contextmanager
def _progress(source, t0_us: int | None, duration_us: int | None):
    """A progress bar over the recording's time span (a live stream: over --duration, or none),
    showing the real-time factor; yields run_recording's on_progress."""
    span_us = duration_us if t0_us is None or duration_us is not None else source.t_end_us - t0_us
    with progress_bar("run", None if span_us is None else max(span_us / 1e3, 1e-3), note=True) as bar:
        start = [t0_us]

        def on_progress(t_us: int, wall_s: float) -> None:
            if start[0] is None:  # a live stream: its first event
                start[0] = t_us
            done_ms = (t_us - start[0]) / 1e3
            bar.set(done_ms, f"{done_ms / 1e3 / wall_s:.2f}x real time" if wall_s > 0 else "")

        yield on_progress
