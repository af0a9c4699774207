"""`evaedge eval`: EPE, AE, 1PE, 3PE, 5PE of a flows file against ground truth, overall and per bin."""

from __future__ import annotations

import json
import math
from enum import Enum
from pathlib import Path
from typing import Annotated, Optional

import typer

from evaedge.commands._common import SensorOption, SizeOption, reader_options
from evaedge.commands._progress import progress_bar
from evaedge.fileio import atomic_output, check_output
from evaedge.units import format_duration

_COLUMNS = ("EPE", "AE", "1PE", "3PE", "5PE")


class Vote(str, Enum):  # evaluation.metrics.VOTES
    nearest = "nearest"
    bilinear = "bilinear"


def evaluate(
    flows: Annotated[Path, typer.Argument(help="flows.h5 written by `evaedge run`.")],
    gt: Annotated[Optional[Path], typer.Argument(help="Ground truth in the same layout with a valid mask "
                                                      "(flow_gt.h5 from `evaedge synth`).")] = None,
    json_out: Annotated[Optional[Path], typer.Option("--json", metavar="OUT",
                                                     help="Also write the report as JSON.")] = None,
    events: Annotated[Optional[Path], typer.Option("--events", metavar="REC", help="Without ground truth: "
                                                   "score FLOWS on the events of REC by RFWL, per bin, beside "
                                                   "zero flow and the best global integer shift.")] = None,
    vote: Annotated[Vote, typer.Option("--vote", help="With --events: how a warped event votes (nearest "
                                       "does not blur sub-pixel warps; docs/rfwl.md).")] = Vote.nearest,
    size: SizeOption = None,
    sensor: SensorOption = None,
    strict: Annotated[bool, typer.Option("--strict", help="Exit 1 when any frame of either file has no "
                                                          "match (the warning alone otherwise).")] = False,
) -> None:
    """Score FLOWS against GT: frames are matched by (t_us, window_start_us); metrics pool the valid
    pixels of all matched frames, overall and per bin index (bin k = flow over k·τ). EPE in px,
    AE in degrees (angle between (u, v, 1) vectors), nPE in percent of pixels with error > n px."""
    # lazy: the metrics (numpy) load when the command runs, not at every CLI start
    from evaedge.evaluation.metrics import evaluate_files

    if json_out is not None:
        check_output(json_out, [flows, gt if gt is not None else events])

    warning = ""
    if events is not None:
        from evaedge.evaluation.events_report import format_events_report  # lazy, as the metrics
        report = _events_report(flows, events, vote.value, reader_options(size=size, sensor=sensor))
        typer.echo(format_events_report(report))
    elif gt is None:
        raise typer.BadParameter("give GT (a ground-truth file) or --events REC", param_hint="GT")
    else:
        report = evaluate_files(flows, gt)
        typer.echo(format_report(report))
        warning = unmatched_warning(report)
        if warning:
            typer.echo(f"warning: {warning}", err=True)
    if json_out is not None:
        with atomic_output(json_out) as tmp:
            Path(tmp).write_text(json.dumps(_jsonable(report), indent=2) + "\n")
        typer.echo(f"wrote {json_out}")
    if warning and strict:
        raise typer.Exit(1)


def _events_report(flows: Path, events: Path, vote: str, options: dict) -> dict:
    """events_report with a progress bar over the windows."""
    from evaedge.evaluation.events_report import events_report  # lazy, as the metrics

    with progress_bar("eval --events", 1, unit="windows") as bar:
        def on_window(done: int, total: int) -> None:
            bar.set_total(total)
            bar.set(done)

        return events_report(flows, events, vote=vote, on_window=on_window, reader_kwargs=options or None)


def unmatched_warning(report: dict) -> str:
    """'' when every frame found its match; else how many did not, and the likely cause."""
    lost_flows, lost_gt = report["unmatched_flows"], report["unmatched_gt"]
    if not lost_flows and not lost_gt:
        return ""
    text = (f"{lost_flows} of {lost_flows + report['frames']} flow frames and {lost_gt} of "
            f"{lost_gt + report['frames']} ground-truth frames have no match; the scores cover the "
            f"{report['frames']} matched frames only")
    layouts = report.get("windows", {})
    if layouts and layouts["flows"] != layouts["gt"]:
        text += f" ({windows_mismatch(layouts['flows'], layouts['gt'])})"
    return text


def windows_mismatch(flows: dict, gt: dict) -> str:
    """The two files' window layouts and the option that makes them agree."""
    def describe(w: dict) -> str:
        bins = "?" if w.get("bins_per_window") is None else w["bins_per_window"]
        tau = "?" if w.get("tau_us") is None else format_duration(w["tau_us"])
        return f"τ = {tau}, {bins} bins per window"
    return (f"flows: {describe(flows)}; gt: {describe(gt)}: use the same --tau and --bins in "
            f"`evaedge synth` and `evaedge run`")


def format_report(report: dict) -> str:
    """A fixed-width table: one row overall, then one per bin index."""
    tau = format_duration(report["tau_us"])
    lines = [f"{report['flows']} vs {report['gt']}: {report['frames']} frames matched "
             f"(unmatched: {report['unmatched_flows']} in flows, {report['unmatched_gt']} in gt), "
             f"tau = {tau}",
             f"{'bin':>7} {'dt':>8} {'frames':>6} " + " ".join(f"{c:>7}" for c in _COLUMNS)]
    lines.append(_row("all", "", report["frames"], report["overall"]))
    for b, m in report["per_bin"].items():
        lines.append(_row(str(b), format_duration(b * report["tau_us"]), m["frames"], m))
    return "\n".join(lines)


def _row(label: str, dt: str, frames: int, m: dict) -> str:
    return f"{label:>7} {dt:>8} {frames:>6} " + " ".join(f"{m[c]:>7.3f}" for c in _COLUMNS)


def _jsonable(report: dict) -> dict:
    """JSON has no NaN: empty metrics become null; bin keys become strings."""
    def clean(v):
        if isinstance(v, dict):
            return {str(k): clean(x) for k, x in v.items()}
        return None if isinstance(v, float) and math.isnan(v) else v
    return clean(report)
