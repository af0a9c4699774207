"""Outputs: checked before any work starts, written under a temporary name, renamed at the end.

`check_output(path, inputs, force)` is the one policy every command applies before it reads
anything: the output is not (and does not resolve to) one of its inputs, is not a directory, its
parent is a writable directory (or can be made), and an existing file is replaced only with
`force`. `atomic_output(path)` then writes to `.NAME.tmp-PID` beside it and renames only on
success, so a failed or interrupted command never leaves a half-written output and never
destroys what was there. (The CLI turns SIGTERM into an exit that runs the same clean-up as
Ctrl-C.)
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path
from typing import Iterable, Iterator

from evaedge.errors import EvaedgeError


def check_output(path: str | os.PathLike, inputs: Iterable[str | os.PathLike | None] = (),
                 force: bool = True, option: str = "--force") -> Path:
    """Raise EvaedgeError("<path>: <problem>") unless `path` can be written without losing
    anything; returns it as a Path."""
    out = Path(path)
    for source in inputs:
        if source is not None and _same_file(out, Path(source)):
            raise EvaedgeError(f"{out}: is also an input ({source}); choose another output name")
    if out.is_dir():
        raise EvaedgeError(f"{out}: is a directory; give a file name for the output")
    if out.exists() and not force:
        raise EvaedgeError(f"{out}: already exists; pass {option} to replace it")
    parent = _existing_parent(out)
    if not parent.is_dir():
        raise EvaedgeError(f"{out}: cannot create it, {parent} is not a directory")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise EvaedgeError(f"{out}: cannot write in {parent} (permission denied)")
    return out


def check_output_dir(path: str | os.PathLike, names: Iterable[str] = (),
                     inputs: Iterable[str | os.PathLike | None] = ()) -> Path:
    """The same policy for a folder of outputs: not an existing file, creatable and writable;
    each of `names` inside it is checked with check_output (against `inputs`)."""
    folder = Path(path)
    if folder.exists() and not folder.is_dir():
        raise EvaedgeError(f"{folder}: is a file, expected a folder for the outputs")
    parent = _existing_parent(folder / "x")
    if not parent.is_dir():
        raise EvaedgeError(f"{folder}: cannot create it, {parent} is not a directory")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise EvaedgeError(f"{folder}: cannot write in {parent} (permission denied)")
    inputs = list(inputs)
    for name in names:
        check_output(folder / name, inputs)
    return folder


def _same_file(a: Path, b: Path) -> bool:
    if a.exists() and b.exists():
        return os.path.samefile(a, b)
    return a.resolve() == b.resolve()


def _existing_parent(path: Path) -> Path:
    """The nearest ancestor that exists (the directories below it would be created)."""
    parent = path.absolute().parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    return parent


class AtomicOutput:
    """A temporary path beside `path` (`.tmp`), renamed onto `path` by `commit()` or removed by
    `discard()`. As a context manager (`atomic_output`) it commits when the block succeeds."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        _make_parent(self.path)
        self.tmp = self.path.with_name(f".{self.path.name}.tmp-{os.getpid()}")

    def commit(self) -> None:
        os.replace(self.tmp, self.path)

    def discard(self) -> None:
        with contextlib.suppress(FileNotFoundError):
            self.tmp.unlink()

    @contextlib.contextmanager
    def committing(self, ok: bool = True) -> Iterator[None]:
        """Commit after the block if `ok` and it raised nothing; else discard."""
        try:
            yield
            if ok:
                self.commit()
        finally:
            self.discard()  # after a commit there is nothing left to remove

    def __enter__(self) -> Path:
        return self.tmp

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            try:
                self.commit()
            finally:
                self.discard()
        else:
            self.discard()


def atomic_output(path: str | os.PathLike) -> AtomicOutput:
    """`with atomic_output(path) as tmp:` write tmp; renamed onto `path` only if the block succeeds."""
    return AtomicOutput(path)


def _make_parent(path: Path) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError):
        raise EvaedgeError(f"{path}: cannot create it, a parent is not a directory") from None
    except PermissionError:
        raise EvaedgeError(f"{path}: cannot create its directory (permission denied)") from None
