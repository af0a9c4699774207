"""The `evaedge` command line: thin commands over library functions (one module per command).

Every command turns an EvaedgeError (bad input) into one line on stderr and exit code 1; no
traceback. Every command module is imported at start-up (its options make the help), so each keeps
its heavy imports (numpy, onnxruntime, torch, rich) inside its function: `evaedge --help` loads
none of them, and the runtime commands never load torch. A bad option value is one `error:` line
too (exit 2, as click does), a TruncatedFileWarning one `warning:` line, and SIGTERM cleans up
like Ctrl-C (exit 143).
"""

from __future__ import annotations

import functools
import importlib
import signal
import sys
from typing import Annotated
import threading
import warnings

import typer
from typer.core import TyperGroup

from evaedge import __version__
from evaedge.errors import EvaedgeError

try:  # typer >= 0.17 vendors click
    from typer._click.exceptions import ClickException, NoArgsIsHelpError
except ImportError:  # pragma: no cover
    from click.exceptions import ClickException, NoArgsIsHelpError


class _OneLineErrors(TyperGroup):
    """Usage errors as `error: <problem> (see <command> --help)` instead of typer's box; our own
    warnings as `warning: <message>`; SIGTERM as an exit that runs every clean-up."""

    def main(self, args=None, prog_name=None, complete_var=None, standalone_mode=True, **extra):
        if not standalone_mode:
            return super().main(args, prog_name, complete_var, False, **extra)
        with warnings.catch_warnings(), _sigterm_exits():
            warnings.showwarning = _show_warning
            try:
                code = super().main(args, prog_name, complete_var, False, **extra)
            except NoArgsIsHelpError as exc:  # the help is already printed
                sys.exit(exc.exit_code)
            except ClickException as exc:
                hint = f" (see {exc.ctx.command_path} --help)" if getattr(exc, "ctx", None) else ""
                typer.echo(f"error: {exc.format_message()}{hint}", err=True)
                sys.exit(exc.exit_code)
            except typer.Abort:
                typer.echo("aborted", err=True)
                sys.exit(1)
        sys.exit(code if isinstance(code, int) else 0)


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    if category.__module__.startswith("evaedge."):
        typer.echo(f"warning: {message}", err=True)
    else:
        sys.stderr.write(warnings.formatwarning(message, category, filename, lineno, line))


class _sigterm_exits:
    """SIGTERM -> SystemExit(143) in the main thread, so `finally` blocks remove temporary files."""

    def __enter__(self):
        self.previous = None
        if threading.current_thread() is threading.main_thread():
            self.previous = signal.signal(signal.SIGTERM, _terminated)

    def __exit__(self, *exc) -> None:
        if self.previous is not None:
            signal.signal(signal.SIGTERM, self.previous)


def _terminated(signum, frame) -> None:
    typer.echo("terminated", err=True)
    raise SystemExit(143)


app = typer.Typer(cls=_OneLineErrors, no_args_is_help=True, add_completion=False,
                  pretty_exceptions_enable=False,
                  context_settings={"help_option_names": ["-h", "--help"]},  # inherited by every command
                  help="EVA-Flow on the edge: synthesize, train, export, run and profile "
                       "event-camera optical flow, bin by bin.")


def _print_version(value: bool) -> None:
    if value:
        typer.echo(f"evaedge {__version__}")
        raise typer.Exit()


@app.callback()
def _options(
    version: Annotated[bool, typer.Option("--version", "-V", callback=_print_version, is_eager=True,
                                          help="Print the version and exit.")] = False,
) -> None:
    pass  # the app's own options only; its help text is the Typer's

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
    ("dsec-submit", "dsec_submit", "dsec_submit"),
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


# Every command module loads here, for --help; their heavy imports wait inside the commands.
for _name, _module, _func in COMMANDS:
    _command = getattr(importlib.import_module(f"evaedge.commands.{_module}"), _func)
    app.command(_name)(_clear_errors(_command))


def main() -> None:
    app(prog_name="evaedge")


if __name__ == "__main__":
    sys.exit(main())
