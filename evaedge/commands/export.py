"""`evaedge export CKPT`: the per-bin step graph as one ONNX file, checked against PyTorch."""

from __future__ import annotations

from enum import Enum
from pathlib import Path
from typing import Annotated, Optional

import typer

from evaedge.fileio import check_output
from evaedge.commands._common import require_extra
from evaedge.commands.inspect import contract_lines, describe

INT8_GOAL = 1.35  # issue 13: int8 must be at least this much faster to be worth shipping


class Precision(str, Enum):
    fp32 = "fp32"
    int8 = "int8"


def _default_output(checkpoint: Path, precision: str) -> Path:
    return checkpoint.with_name(checkpoint.stem + (".int8" if precision == "int8" else "") + ".onnx")


def export(
    checkpoint: Annotated[Path, typer.Argument(help="An evaedge checkpoint (.pt) from `evaedge train`.")],
    output: Annotated[Optional[Path], typer.Option(
        "-o", "--output", help="Output .onnx file (default: CKPT with .onnx, or .int8.onnx).")] = None,
    height: Annotated[Optional[int], typer.Option(
        help="Input height, a multiple of 32 (default: the training height, padded up to one).")] = None,
    width: Annotated[Optional[int], typer.Option(
        help="Input width, a multiple of 32 (default: the training width, padded up to one).")] = None,
    precision: Annotated[Precision, typer.Option(
        help="fp32, or int8: static QDQ of the ConvGRU convs only (uint8 activations, per-channel "
             "int8 weights, percentile ranges from moving- and still-camera UVG bins); the rest "
             "stays fp32. Measured, 1 thread, 256x320, fp32/int8 step time: default (small) preset "
             "x1.29 on an AMD EPYC (AVX2, 2026-12-23; x1.02 on 2026-12-22: it varies with the load), "
             "x1.14 on a Xeon @ 2.00GHz (AVX-512, no VNNI); edge x0.93-1.00 (its step is mostly "
             "elementwise work); goal x1.35. The int8 convs themselves run ~1.6x faster; the fp32 "
             "rest of the step (~40%) caps the gain. Final-bin EPE x0.996 of fp32 (default). See "
             "docs/int8.md. fp16 is not offered: it does not speed up x86 CPUs (onnxruntime inserts "
             "casts).")] = Precision.fp32,
    opset: Annotated[int, typer.Option(help="ONNX opset (>= 16).")] = 17,
    dynamic: Annotated[bool, typer.Option(
        "--dynamic", help="Symbolic H and W: one file for every sensor size (multiples of 32).")] = False,
    calibration: Annotated[Optional[Path], typer.Option(
        help="int8: calibrate on this recording (any supported format) instead of a synth one.")] = None,
    no_simplify: Annotated[bool, typer.Option(
        "--no-simplify", help="Skip graph simplification (onnxslim).")] = False,
) -> None:
    """Export the per-bin step graph (contract in docs/design.md) as one ONNX file, and check it.

    Prints node counts before/after simplification, MACs per step counted from the graph, and parity.

    Parity: the ONNX step loop (onnxruntime) vs the PyTorch window forward over two chained windows.

    fp32 must agree within 1e-4 px, or the export fails with the figure and writes nothing.
    """
    require_extra("export")
    out = check_output(output or _default_output(checkpoint, precision.value),
                       [checkpoint, calibration])
    export_checkpoint(checkpoint, out, height=height, width=width, precision=precision.value, opset=opset,
                      dynamic=dynamic, calibration=calibration, simplify=not no_simplify)


def export_checkpoint(checkpoint: Path, out: Path, *, height: int | None = None, width: int | None = None,
                      precision: str = "fp32", opset: int = 17, dynamic: bool = False,
                      calibration: Path | None = None, simplify: bool = True) -> None:
    """What `evaedge export` does once its output is checked (`adapt --export` too): the export
    with a spinner and a line per stage, then the report and the contract."""
    # lazy: torch (the export extra) and rich load only when an export runs
    from evaedge.export import export_step_graph
    from rich.console import Console

    console = Console(stderr=True)
    with console.status("loading the checkpoint") as status:
        def log(message: str) -> None:  # one line per stage, and a spinner while it runs
            console.print(f"  .. {message}", highlight=False)
            status.update(message)

        report = export_step_graph(
            checkpoint, out, height=height, width=width, precision=precision, opset=opset,
            dynamic=dynamic, calibration=calibration,
            simplifier="onnxslim" if simplify else "none", log=log)
    for line in _report_lines(report):
        typer.echo(line)
    lines = contract_lines(describe(out))
    typer.echo("\n".join(lines[:lines.index("  metadata")]))  # `evaedge inspect` shows the rest


def _report_lines(report) -> list[str]:
    macs = report.macs
    agree = (macs.conv_macs - report.torch_macs) / max(report.torch_macs, 1)
    simplified = ("(not simplified)" if report.simplifier == "none" else
                  f"-> {report.nodes_after} after {report.simplifier} ({report.simplify_s:.2f} s)")
    lines = [f"wrote {report.path} in {report.total_s:.1f} s",
             f"  graph     {report.nodes_before} nodes traced ({report.export_s:.2f} s, opset "
             f"{report.opset}) {simplified}"]
    lines += [f"  {p.line()}  [ok <= 1e-4]" for p in report.parity]
    lines.append(f"  MACs      {macs.summary()}; PyTorch count {report.torch_macs:,} ({agree:+.2%})")
    if report.int8 is not None:
        lines.append(f"  {report.int8.line()}")
        if report.int8.speed_ratio < INT8_GOAL:
            lines.append(f"  note: int8 measured only {report.int8.speed_ratio:.2f}x the speed of fp32 "
                         f"here (goal {INT8_GOAL}x; the fp32 rest of the step caps the gain, docs/int8.md): "
                         "fp32 may be the better export")
    return lines
