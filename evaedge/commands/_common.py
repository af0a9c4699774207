"""Small helpers shared by the commands."""

from __future__ import annotations

import typer

from ..units import parse_duration


def duration_us(text: str) -> int:
    """typer parser for durations: "5ms" -> 5000."""
    try:
        return parse_duration(text)
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from None


def require_extra(extra: str):
    """Import guard for torch-backed commands: one line that says what to install."""
    try:
        import torch  # noqa: F401
    except ImportError:
        typer.echo(f"error: this command needs PyTorch: pip install 'evaedge[{extra}]'", err=True)
        raise typer.Exit(1) from None
