"""`evaedge run`: stream a recording bin by bin through a step model, write flows.h5 (+ PNGs)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from ..units import format_duration
from ._common import duration_us


def run(
    events: Annotated[Path, typer.Argument(help="Event recording (DSEC-layout .h5 or any supported format).")],
    model: Annotated[Optional[Path], typer.Option("--model", "-m", help="Step model: an .onnx path or an embedded model by name (edge, default; see `evaedge models`); default: the embedded default.")] = None,
    tau_us: Annotated[Optional[int], typer.Option("--tau", parser=duration_us, metavar="DURATION", help="Bin spacing τ, e.g. 5ms (default: the model's; another τ is allowed and reported).")] = None,
    bins: Annotated[Optional[int], typer.Option("--bins", min=2, help="Bins per window N (default: the model's).")] = None,
    window_us: Annotated[Optional[int], typer.Option("--window", parser=duration_us, metavar="DURATION", help="Window length (N−1)·τ instead of --bins, e.g. 100ms.")] = None,
    start_us: Annotated[Optional[int], typer.Option("--start-us", help="Start of the first window, absolute µs (default: the recording's start).")] = None,
    out: Annotated[Path, typer.Option("--out", "-o", help="Output flows file.")] = Path("flows.h5"),
    viz: Annotated[Optional[Path], typer.Option("--viz", help="Write flow-colour PNGs of each window's final flow here.")] = None,
    viz_all: Annotated[bool, typer.Option("--viz-all", help="With --viz: a PNG for every frame, not only window ends.")] = False,
    profile: Annotated[bool, typer.Option("--profile", help="Print per-stage latency, throughput and MAC rate.")] = False,
    rectify_map: Annotated[Optional[Path], typer.Option("--rectify-map", help="DSEC rectify_map.h5: bin at the distorted pixel, resample into the rectified frame (flows line up with DSEC's rectified ground truth).")] = None,
    threads: Annotated[Optional[int], typer.Option("--threads", min=1, help="onnxruntime intra-op threads (default: physical cores).")] = None,
) -> None:
    """Stream EVENTS through the model every τ and write the flows (displacement from each window's
    start to each bin centre) to flows.h5."""
    from ..events import open_events
    from ..events.rectify import Rectifier
    from ..runtime import Runtime, resolve_model_path
    from ..runtime.pipeline import run_recording
    from ..runtime.profile import StageTimer, make_report

    timer = StageTimer() if profile else None
    with open_events(events) as source:  # the recording first: its errors name the user's file
        rectifier = None if rectify_map is None else Rectifier(rectify_map)
        runtime = Runtime(resolve_model_path(model), threads=threads)
        tau, n_bins = resolve_timing(runtime.contract, tau_us, bins, window_us)
        with _progress(source, start_us) as on_progress:
            result = run_recording(runtime, source, out_path=out, tau_us=tau, bins=n_bins,
                                   start_us=start_us, viz_dir=viz, viz_all=viz_all, timer=timer,
                                   on_progress=on_progress, rectifier=rectifier)
    for line in summary_lines(runtime, result, events):
        typer.echo(line)
    if profile:
        h, w = result.model_input
        report = make_report(runtime, timer, height=h, width=w, tau_us=tau,
                             latencies_s=result.latencies_s, wall_s=result.wall_s, bins=result.bins)
        for line in report.lines():
            typer.echo(line)


def resolve_timing(contract, tau_us, bins, window_us) -> tuple[int, int]:
    """(τ, N) from the options and the model's defaults."""
    tau = tau_us or contract.tau_us
    if tau <= 0:
        raise typer.BadParameter("--tau must be positive")
    if bins is not None and window_us is not None:
        raise typer.BadParameter("give --bins or --window, not both")
    if window_us is None:
        return tau, bins or contract.bins_per_window
    if window_us <= 0 or window_us % tau:
        raise typer.BadParameter(f"--window {format_duration(window_us)} is not a positive "
                                 f"multiple of τ = {format_duration(tau)}")
    return tau, window_us // tau + 1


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
    covered_s = result.bins * result.tau_us / 1e6
    rtf = covered_s / result.wall_s if result.wall_s else 0.0
    lines.append(f"wrote {result.out_path}: {result.frames} frames, {result.windows} full windows, "
                 f"{covered_s:.2f} s of events in {result.wall_s:.2f} s (real-time factor {rtf:.2f}x)"
                 + (f", {result.resets - 1} time-jump resets" if result.resets > 1 else ""))
    if result.pngs:
        lines.append(f"wrote {len(result.pngs)} PNGs to {Path(result.pngs[0]).parent}")
    return lines


class _progress:
    """A rich progress bar over the recording's time span, showing the real-time factor."""

    def __init__(self, source, start_us):
        from ..runtime.pipeline import recording_start_us

        self.t0 = recording_start_us(source) if start_us is None else int(start_us)
        self.total_ms = max((source.t_end_us - self.t0) / 1e3, 1e-3)
        self.bar = None

    def __enter__(self):
        from rich.console import Console
        from rich.progress import (BarColumn, Progress, TaskProgressColumn, TextColumn,
                                   TimeRemainingColumn)

        console = Console(stderr=True)
        self.bar = Progress(TextColumn("run"), BarColumn(), TaskProgressColumn(),
                            TextColumn("{task.fields[rtf]}"), TimeRemainingColumn(),
                            console=console, transient=True, disable=not console.is_terminal)
        self.bar.__enter__()
        self.task = self.bar.add_task("run", total=self.total_ms, rtf="")
        return self.update

    def update(self, chunk_end_us, result, wall_s):
        done_ms = (chunk_end_us - self.t0) / 1e3
        rtf = f"{done_ms / 1e3 / wall_s:.2f}x real time" if wall_s > 0 else ""
        self.bar.update(self.task, completed=min(done_ms, self.total_ms), rtf=rtf)

    def __exit__(self, *exc):
        self.bar.__exit__(*exc)
        return False

