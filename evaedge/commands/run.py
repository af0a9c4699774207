"""`evaedge run`: stream a recording bin by bin through a step model, write flows.h5 (+ PNGs)."""

from __future__ import annotations

import contextlib
from enum import Enum
from pathlib import Path
from typing import Annotated, Optional

import typer

from evaedge.fileio import check_output, check_output_dir
from evaedge.units import MAX_TAU_US, format_duration
from evaedge.commands._common import SpinOption, TopicOption, duration_us, pixels
from evaedge.commands._progress import progress_bar


class Store(str, Enum):  # flowio.STORE_MODES
    all = "all"
    final = "final"


class FlowDtype(str, Enum):  # flowio.FLOW_DTYPES
    float32 = "float32"
    float16 = "float16"


def run(
    events: Annotated[Path, typer.Argument(help="Event recording (DSEC-layout .h5 or any supported format).")],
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
        help="A flow video (out.mp4 / out.gif: events | flow colour | colour key, needs evaedge[video]) or a "
             "folder for flow-colour PNGs, of each window's final flow.")] = None,
    viz_all: Annotated[bool, typer.Option(
        "--viz-all", help="With --viz: a PNG for every frame, not only window ends.")] = False,
    profile: Annotated[bool, typer.Option(
        "--profile", help="Print per-stage latency, throughput and MAC rate.")] = False,
    rectify_map: Annotated[Optional[Path], typer.Option(
        "--rectify-map",
        help="DSEC rectify_map.h5: bin at the distorted pixel, resample into the rectified frame (flows line "
             "up with DSEC's rectified ground truth).")] = None,
    threads: Annotated[Optional[int], typer.Option(
        "--threads", min=1, help="onnxruntime intra-op threads (default: physical cores).")] = None,
    spin: SpinOption = False,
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
        help="With --viz: the displacement at full colour, the same in every frame, e.g. 5px (default: from "
             "the first frame).")] = None,
    viz_arrows: Annotated[int, typer.Option(
        "--viz-arrows", min=0, metavar="PX", help="With a --viz video: a flow arrow every PX pixels (0: none).")] = 0,
    topic: TopicOption = None,
    store: Annotated[Store, typer.Option(
        "--store",
        help="Frames kept in the output: all (every bin) or final (each window's last bin only).")] = Store.all,
    dtype: Annotated[FlowDtype, typer.Option(
        "--dtype",
        help="flows.h5 flow precision (float16 halves the file; ~1e-3 relative error).")] = FlowDtype.float32,
) -> None:
    """Stream EVENTS through the model every τ and write the flows (displacement from each window's
    start to each bin centre) to flows.h5."""
    from evaedge.events import open_events
    from evaedge.events.rectify import Rectifier
    from evaedge.runtime import Runtime, resolve_model_path
    from evaedge.runtime.pipeline import run_recording
    from evaedge.runtime.live import live_stats, stats_lines, write_stats
    from evaedge.runtime.profile import StageTimer, make_report

    out = check_output(out or default_flows_path(events), [events, model, rectify_map], force)
    if viz is not None:
        check_output_dir(viz, inputs=[events])
    timer = StageTimer() if profile or stats is not None else None
    with open_events(events, topic=topic) as source:  # the recording first: its errors name the user's file
        rectifier = None if rectify_map is None else Rectifier(rectify_map)
        runtime = Runtime(resolve_model_path(model), threads=threads, spin=spin)
        tau, n_bins = resolve_timing(runtime.contract, tau_us, bins, window_us)
        with _progress(source, start_us) as on_progress:
            result = run_recording(runtime, source, out_path=out, tau_us=tau, bins=n_bins,
                                   start_us=start_us, viz_dir=viz, viz_all=viz_all, timer=timer,
                                   on_progress=on_progress, rectifier=rectifier, realtime=realtime,
                                   store=store.value, dtype=dtype.value, viz_scale_px=viz_scale,
                                   viz_arrow_step=viz_arrows)
    for line in summary_lines(runtime, result, events):
        typer.echo(line)
    live = None if timer is None else live_stats(result, timer.samples.get("inference", []), result.dropped_bins)
    if stats is not None:
        write_stats(stats, live)
        typer.echo(f"wrote {stats}")
    if profile:
        h, w = result.model_input
        report = make_report(runtime, timer, height=h, width=w, tau_us=tau,
                             latencies_s=result.latencies_s, wall_s=result.wall_s, bins=result.bins)
        for line in report.lines() + stats_lines(live):
            typer.echo(line)


def resolve_timing(contract, tau_us, bins, window_us) -> tuple[int, int]:
    """(τ, N) from the options and the model's defaults."""
    tau = contract.tau_us if tau_us is None else tau_us
    if not 0 < tau <= MAX_TAU_US:
        raise typer.BadParameter(f"--tau must be positive and at most {format_duration(MAX_TAU_US)}",
                                 param_hint="--tau")
    if bins is not None and window_us is not None:
        raise typer.BadParameter("give --bins or --window, not both")
    if window_us is None:
        return tau, bins or contract.bins_per_window
    if window_us <= 0 or window_us % tau:
        raise typer.BadParameter(f"--window {format_duration(window_us)} is not a positive "
                                 f"multiple of τ = {format_duration(tau)}")
    return tau, window_us // tau + 1


def default_flows_path(events: Path) -> Path:
    """rec.raw -> rec.flows.h5 (in the current folder: the recording's may be read-only)."""
    return Path(Path(events).stem + ".flows.h5")


def summary_lines(runtime, result, events) -> list[str]:
    c = runtime.contract
    h, w = result.sensor
    mh, mw = result.model_input
    size = f"{w}x{h}" + ("" if (mh, mw) == (h, w) else f" (padded to {mw}x{mh} for the model)")
    lines = [f"{events}: {size}, window start {result.t0_us} us"]
    tau_note = "" if result.tau_us == c.tau_us else \
        f" (model trained with τ = {format_duration(c.tau_us)}: running at another τ)"
    lines.append(f"τ = {format_duration(result.tau_us)}{tau_note}, {result.bins_per_window} bins per "
                 f"window ({format_duration((result.bins_per_window - 1) * result.tau_us)})")
    total_bins = result.bins + result.dropped_bins  # a live run steps some, drops the rest
    covered_s = total_bins * result.tau_us / 1e6
    rtf = covered_s / result.wall_s if result.wall_s else 0.0
    lines.append(f"wrote {result.out_path}: {result.frames} frames, {result.windows} full windows, "
                 f"{covered_s:.2f} s of events in {result.wall_s:.2f} s (real-time factor {rtf:.2f}x)"
                 + (f", live: {result.dropped_bins} of {total_bins} bins dropped (steps slower than τ)"
                    if result.dropped_bins else "")
                 + (f", {result.resets - 1} time-jump resets" if result.resets > 1 else "")
                 + (f"; {result.stored} stored (window-final)" if result.stored != result.frames else ""))
    if result.dropped_bins and not runtime.spin:
        lines.append("hint: on a machine that runs nothing else, --spin (busy-waiting onnxruntime threads) "
                     "steps faster and drops fewer bins (docs/live.md)")
    if result.pngs:
        lines.append(f"wrote {len(result.pngs)} PNGs to {Path(result.pngs[0]).parent}")
    if result.video:
        lines.append(f"wrote {result.video}: {result.video_frames} video frames")
    return lines


@contextlib.contextmanager
def _progress(source, start_us):
    """A progress bar over the recording's time span, showing the real-time factor; yields
    run_recording's on_progress."""
    from evaedge.runtime.pipeline import recording_start_us

    t0 = recording_start_us(source) if start_us is None else int(start_us)
    with progress_bar("run", max((source.t_end_us - t0) / 1e3, 1e-3), note=True) as bar:
        def on_progress(chunk_end_us, result, wall_s):
            done_ms = (chunk_end_us - t0) / 1e3
            bar.set(done_ms, f"{done_ms / 1e3 / wall_s:.2f}x real time" if wall_s > 0 else "")

        yield on_progress

