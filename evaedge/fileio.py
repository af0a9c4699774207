"""Outputs: checked before any work starts, written under a temporary name, renamed at the end.

`check_output(path, inputs, force)` is the one policy every command applies before it reads
anything: the output is not (and does not resolve to) one of its inputs, is not a directory, its
parent is a writable directory (or can be made), and an existing file is replaced only with
`force`. `atomic_output(path)` then writes to `.NAME.tmp-PID` beside it and renames only on
success, so a failed or interrupted command never leaves a half-written output and never
destroys what was there. (The CLI turns SIGTERM into an exit that runs the same clean-up as
Ctrl-C.)

Write faults (a full disk, a file-size limit, a folder that became read-only) are one
EvaedgeError naming the final output; the temporary file is removed. HDF5 cannot survive a failed
write (closing such a file crashes the process), so HDF5 outputs write through a `FaultLatch`:
the first failed write is remembered and later writes are dropped, the file closes normally, and
the writer then raises the fault. A run killed with SIGKILL cannot clean up: the next writer of
the same output removes the `.NAME.tmp-PID` files (and `.NAME.tmp-PID.d` folders) of processes
that are gone, if they are the user's own; a live process's temporary files are never touched.
"""

from __future__ import annotations

import contextlib
import errno
import glob
import io
import os
import re
import shutil
import warnings
from pathlib import Path
from typing import Iterable, Iterator

from evaedge.errors import EvaedgeError

# what an OSError while writing an output means, for its one line
_WRITE_FAULTS = {errno.ENOSPC: "no space left on the device", errno.EFBIG: "file too large "
                 "(a file-size limit)", errno.EDQUOT: "disk quota exceeded",
                 errno.EROFS: "the file system is read-only", errno.EACCES: "permission denied",
                 errno.EPERM: "operation not permitted", errno.EIO: "input/output error"}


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
    `discard()`. As a context manager (`atomic_output`) it commits when the block succeeds. Write
    faults inside the block, and of the rename, become one EvaedgeError naming `path`."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        _make_parent(self.path)
        self.tmp = self.path.with_name(f".{self.path.name}.tmp-{os.getpid()}")
        self.latch: FaultLatch | None = None
        remove_stale_temporaries(self.path)

    def open_latched(self) -> "FaultLatch":
        """The temporary file as a FaultLatch (for HDF5, which must never see a failed write)."""
        try:
            self.latch = FaultLatch(self.tmp)
        except OSError as exc:  # the folder turned read-only (or full) since the checks
            raise write_fault(self.path, exc) from None
        return self.latch

    def check(self) -> None:
        """Raise the write fault the latch saw, if any (a writer calls it as it goes)."""
        if self.latch is not None and self.latch.error is not None:
            raise write_fault(self.path, self.latch.error)

    def commit(self) -> None:
        if self.latch is not None:
            self.latch.close()  # flushed before the rename
        self.check()
        try:
            os.replace(self.tmp, self.path)
        except OSError as exc:
            raise write_fault(self.path, exc) from None

    def discard(self) -> None:
        if self.latch is not None:
            self.latch.close()
        with contextlib.suppress(FileNotFoundError):
            self.tmp.unlink()

    @contextlib.contextmanager
    def committing(self, ok: bool = True) -> Iterator[None]:
        """Commit after the block if `ok` and it raised nothing; else discard."""
        try:
            with self.faults():
                yield
            if ok:
                self.commit()
        finally:
            self.discard()  # after a commit there is nothing left to remove

    @contextlib.contextmanager
    def faults(self) -> Iterator[None]:
        """A write fault in the block (or one the latch saw) as an EvaedgeError naming `path`."""
        try:
            yield
        except EvaedgeError:
            raise
        except Exception as exc:
            if self.latch is not None and self.latch.error is not None:
                raise write_fault(self.path, self.latch.error) from None  # HDF5's echo of it
            if isinstance(exc, OSError) and _is_write_fault(exc, self):
                raise write_fault(self.path, exc) from None
            raise
        self.check()

    def __enter__(self) -> Path:
        return self.tmp

    def __exit__(self, exc_type, exc, tb) -> None:
        try:
            if isinstance(exc, OSError) and _is_write_fault(exc, self):
                raise write_fault(self.path, exc) from None
            if exc_type is None:
                self.commit()
        finally:
            self.discard()


def write_fault(path: str | os.PathLike, exc: OSError) -> EvaedgeError:
    what = _WRITE_FAULTS.get(exc.errno, exc.strerror or str(exc))
    return EvaedgeError(f"{path}: cannot write it: {what}; nothing was written under this name")


def _is_write_fault(exc: OSError, output: AtomicOutput) -> bool:
    """A fault of writing the output (not, say, of reading an input inside the same block)."""
    names = {str(output.tmp), str(output.path)}
    return exc.errno in (errno.ENOSPC, errno.EFBIG, errno.EDQUOT, errno.EROFS) or \
        str(exc.filename) in names or str(exc.filename2) in names


class FaultLatch(io.RawIOBase):
    """A file opened for writing that never fails a write: the first OSError is kept in `error`
    and every later write is dropped (reported as done), so a library that cannot recover from a
    failed write (HDF5) finishes and closes normally; the caller then raises `error`."""

    def __init__(self, path: str | os.PathLike):
        super().__init__()
        self._file = open(path, "w+b", buffering=0)  # unbuffered: a seek never flushes (fails)
        self.error: OSError | None = None

    def readable(self) -> bool:
        return True

    def writable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return True

    def seek(self, offset: int, whence: int = 0) -> int:
        try:
            return self._file.seek(offset, whence)
        except OSError as exc:
            self.error = self.error or exc
            return offset

    def tell(self) -> int:
        return self._file.tell()

    def readinto(self, buffer) -> int:
        try:
            return self._file.readinto(buffer)
        except OSError as exc:
            self.error = self.error or exc
            return 0

    def write(self, data) -> int:
        view = memoryview(data).cast("B")
        done = 0
        while self.error is None and done < view.nbytes:  # a short write (at a limit) goes on
            try:
                written = self._file.write(view[done:])
            except OSError as exc:
                self.error = exc
                break
            if not written:
                self.error = OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
            done += written or 0
        if self.error is not None and done < view.nbytes:
            self.seek(view.nbytes - done, os.SEEK_CUR)  # where the caller expects to be
        return view.nbytes

    def truncate(self, size: int | None = None) -> int:
        return self._guard(self._file.truncate, size) or (size or 0)

    def flush(self) -> None:
        if not self._file.closed:
            self._guard(self._file.flush)

    def close(self) -> None:
        if not self._file.closed:
            self._guard(self._file.close)
        super().close()

    def _guard(self, fn, *args):
        try:
            return fn(*args)
        except OSError as exc:
            self.error = self.error or exc
            return None


class StaleTemporaryWarning(UserWarning):
    """A temporary file of an interrupted run was removed."""


_TEMPORARY = re.compile(r"\.tmp-(\d+)(\.d)?$")


def remove_stale_temporaries(path: str | os.PathLike) -> list[Path]:
    """Remove the `.NAME.tmp-PID[.d]` beside `path` that a killed run of this user left (its
    process is gone); returns them. Another user's, or a live process's, stay."""
    out = Path(path)
    removed = []
    with contextlib.suppress(OSError):
        for entry in out.parent.glob(f".{glob.escape(out.name)}.tmp-*"):
            m = _TEMPORARY.search(entry.name)
            if not m or entry.name != f".{out.name}{m.group(0)}" or not _stale(entry, int(m.group(1))):
                continue
            with contextlib.suppress(OSError):
                shutil.rmtree(entry) if entry.is_dir() and not entry.is_symlink() else entry.unlink()
                removed.append(entry)
                warnings.warn(f"{entry}: removed, the temporary file of an interrupted run "
                              f"(process {m.group(1)} is gone)", StaleTemporaryWarning, stacklevel=3)
    return removed


def _stale(entry: Path, pid: int) -> bool:
    if pid == os.getpid() or entry.lstat().st_uid != os.geteuid():
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    except PermissionError:  # alive, another user's
        return False
    return False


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
