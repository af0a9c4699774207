"""Run the CLI in-process on a fuzz case and judge its answer: exit 0, or exit 1 with exactly
one `error: <name>: ...` line naming one of the files it was given."""

from __future__ import annotations

import traceback
from pathlib import Path

from .kinds import Outcome


def invoke(args: list[str]):
    from typer.testing import CliRunner

    from evaedge.cli import app

    return CliRunner().invoke(app, args)


def judge(result, names: list[str]) -> Outcome:
    """ok (exit 0), error (exit 1, one clean line naming a file of `names`), traceback (an
    exception escaped the CLI), or cli (any other exit, or stderr that is not one such line)."""
    exc = result.exception
    if exc is not None and not isinstance(exc, SystemExit):
        where = traceback.extract_tb(exc.__traceback__)[-1]
        return Outcome("traceback", f"{type(exc).__name__}: {str(exc)[:200]} "
                                    f"({Path(where.filename).name}:{where.lineno})")
    if result.exit_code == 0:
        return Outcome("ok")
    errors = [line for line in result.stderr.strip().splitlines() if not line.startswith("warning: ")]
    if result.exit_code != 1:
        return Outcome("cli", f"exit {result.exit_code}: {result.stderr[-300:]!r}")
    named = errors and any(errors[0].startswith(f"error: {n}: ") for n in names)
    if len(errors) != 1 or not named:
        return Outcome("cli", f"stderr is not one 'error: <file>: ...' line: {result.stderr[-300:]!r}")
    return Outcome("error", errors[0][:300])


def leftovers(folder: Path) -> list[str]:
    """Temporary output files a command left in `folder`."""
    return [p.name for p in folder.iterdir() if ".tmp-" in p.name]
