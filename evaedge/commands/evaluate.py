"""`evaedge eval`: EPE, AE, 1PE, 3PE, 5PE of a flows file against ground truth, overall and per bin."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Annotated, Optional

import typer

from ..units import format_duration

_COLUMNS = ("EPE", "AE", "1PE", "3PE", "5PE")


def evaluate(
    flows: Annotated[Path, typer.Argument(help="flows.h5 written by `evaedge run`.")],
    gt: Annotated[Optional[Path], typer.Argument(help="Ground truth in the same layout with a valid mask "
                                                      "(flow_gt.h5 from `evaedge synth`).")] = None,
    json_out: Annotated[Optional[Path], typer.Option("--json", metavar="OUT",
                                                     help="Also write the report as JSON.")] = None,
    events: Annotated[Optional[Path], typer.Option("--events", metavar="REC", help="Without ground truth: "
                                                   "score FLOWS on the events of REC by RFWL, per bin, beside "
                                                   "zero flow and the best global integer shift.")] = None,
    vote: Annotated[str, typer.Option("--vote", metavar="nearest|bilinear", help="With --events: how a "
                                      "warped event votes (nearest does not blur sub-pixel warps; docs/rfwl.md).")]
    = "nearest",
) -> None:
    """Score FLOWS against GT: frames are matched by (t_us, window_start_us); metrics pool the valid
    pixels of all matched frames, overall and per bin index (bin k = flow over k·τ). EPE in px,
    AE in degrees (angle between (u, v, 1) vectors), nPE in percent of pixels with error > n px."""
    from ..fileio import atomic_output
    from ..metrics import evaluate_files

    if events is not None:
        from ..rfwl_report import events_report, format_events_report
        report = events_report(flows, events, vote=vote)
        typer.echo(format_events_report(report))
    elif gt is None:
        raise typer.BadParameter("give GT (a ground-truth file) or --events REC", param_hint="GT")
    else:
        report = evaluate_files(flows, gt)
        typer.echo(format_report(report))
    if json_out is not None:
        with atomic_output(json_out) as tmp:
            Path(tmp).write_text(json.dumps(_jsonable(report), indent=2) + "\n")
        typer.echo(f"wrote {json_out}")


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
