"""Small helpers shared by the commands."""

from __future__ import annotations

from typing import Annotated, Optional

import typer

from evaedge.units import parse_duration

# --topic of the commands that read recordings (run, convert, adapt): a ROS 2 bag's EventPacket topic
TopicOption = Annotated[Optional[str], typer.Option(
    "--topic", help="ROS 2 bag: the event_camera_msgs/EventPacket topic (default: the only one).")]

# --spin of the commands that step a model (run, profile): Runtime(spin=True), i.e. spin="always"
SpinOption = Annotated[bool, typer.Option(
    "--spin", help="Let onnxruntime's worker threads busy-wait between steps: a faster, steadier step on a "
                   "machine that does nothing else, about 2x slower when other work shares the cores "
                   "(figures: docs/edge.md).")]


def duration_us(text: str) -> int:
    """typer parser for durations: "5ms" -> 5000."""
    try:
        return parse_duration(text)
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from None


def pixels(text: str) -> float:
    """typer parser for a length in pixels: "5px" or "5" -> 5.0 (positive)."""
    value = text.strip().lower().removesuffix("px").strip()
    try:
        px = float(value)
    except ValueError:
        raise typer.BadParameter(f"{text!r} is not a length in pixels, e.g. 5px") from None
    if not px > 0:
        raise typer.BadParameter(f"{text!r}: the scale must be positive")
    return px


def require_extra(extra: str):
    """Import guard for torch-backed commands: one line that says what to install."""
    try:
        import torch  # noqa: F401
    except ImportError:
        typer.echo(f"error: this command needs PyTorch: pip install 'evaedge[{extra}]'", err=True)
        raise typer.Exit(1) from None
