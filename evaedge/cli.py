"""The `evaedge` command line: thin commands over library functions (one module per command).

Every command turns an EvaedgeError (bad input) into one line on stderr and exit code 1; no
traceback. Command modules keep torch imports inside their functions, so `evaedge --help` and the
runtime commands never load torch.
"""

from __future__ import annotations

import functools
import importlib
import sys

import typer

from .errors import EvaedgeError

app = typer.Typer(no_args_is_help=True, add_completion=False, pretty_exceptions_enable=False,
                  help="EVA-Flow on the edge: synthesize, train, export, run and profile "
                       "event-camera optical flow, bin by bin.")

# (command name, module under evaedge.commands, function)
COMMANDS = [
    ("demo", "demo", "demo"),
    ("synth", "synth", "synth"),
    ("train", "train", "train"),
    ("adapt", "adapt", "adapt"),
    ("models", "models", "models"),
    ("export", "export", "export"),
    ("run", "run", "run"),
    ("profile", "profile", "profile"),
    ("inspect", "inspect", "inspect"),
    ("eval", "evaluate", "evaluate"),
    ("convert", "convert", "convert"),
]


def _clear_errors(func):
    """Bad input -> `error: <file>: <problem>` on stderr, exit 1."""

    @functools.wraps(func)
    def wrapper(*args, **kwargs):
        try:
            return func(*args, **kwargs)
        except EvaedgeError as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(1) from None
        except KeyboardInterrupt:
            typer.echo("interrupted", err=True)
            raise typer.Exit(130) from None

    return wrapper


for _name, _module, _func in COMMANDS:
    _command = getattr(importlib.import_module(f"evaedge.commands.{_module}"), _func)
    app.command(_name)(_clear_errors(_command))


def main() -> None:
    app(prog_name="evaedge")


if __name__ == "__main__":
    sys.exit(main())
