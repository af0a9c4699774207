"""`evaedge profile`: where a step model's time goes, per stage, and its MAC rate."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from evaedge.commands._common import SpinOption

DEFAULT_HEIGHT, DEFAULT_WIDTH = 480, 640  # a dynamic model's size when none is given (runtime.profile)


def profile(
    model: Annotated[Optional[Path], typer.Argument(
        help="Step model: an .onnx path or an embedded model's name (edge, default; see `evaedge "
        "models`); default: the embedded default.")] = None,
    steps: Annotated[int, typer.Option("--steps", min=2, help="Timed bins (after the warm-up).")] = 100,
    threads: Annotated[Optional[int], typer.Option(
        "--threads", min=1, help="onnxruntime intra-op threads (default: physical cores).")] = None,
    spin: SpinOption = False,
    json_out: Annotated[bool, typer.Option("--json", help="Print the report as JSON (for scripts).")] = False,
    height: Annotated[Optional[int], typer.Option(
        "--height", help=f"Input height for a dynamic model (default {DEFAULT_HEIGHT}).")] = None,
    width: Annotated[Optional[int], typer.Option(
        "--width", help=f"Input width for a dynamic model (default {DEFAULT_WIDTH}).")] = None,
    event_rate: Annotated[float, typer.Option(
        "--event-rate", help="Events per second in the generated recording.")] = 2e6,
    warmup: Annotated[int, typer.Option("--warmup", min=0, help="Untimed steps first.")] = 10,
) -> None:
    """Run a random recording of STEPS bins through read -> UVG -> model -> flows.h5 and report
    p50/p90/p99/max per stage, end-to-end latency, bins/s, real-time factor and GMAC/s against a
    float32 matmul measured in the same process."""
    # lazy: rich and the runtime load when the command runs, not at every CLI start
    from rich.console import Console

    from evaedge.runtime import Runtime, resolve_model_path
    from evaedge.runtime.profile import profile_model

    runtime = Runtime(resolve_model_path(model), threads=threads, spin=spin)
    if runtime.contract.dynamic and (height is None or width is None):
        h, w = runtime.contract.resolve_size(height or DEFAULT_HEIGHT, width or DEFAULT_WIDTH)
        typer.echo(f"note: {runtime.path} takes any size: profiling at {w}x{h} (the default for the "
                   f"side not given; --height H --width W for your sensor)", err=True)
    with Console(stderr=True).status(f"profiling {steps} steps ..."):
        report = profile_model(runtime, steps=steps, height=height or DEFAULT_HEIGHT,
                               width=width or DEFAULT_WIDTH,
                               event_rate=event_rate, warmup=warmup)
    if json_out:
        typer.echo(report.to_json())
    else:
        for line in report.lines():
            typer.echo(line)
