"""Pick the reader for a file by its content (magic bytes) first and its extension second."""

from __future__ import annotations

import os

from ..errors import EvaedgeError
from .array import EventArray
from .source import EventSource


def open_events(path: str | os.PathLike) -> EventSource:
    """Open any supported recording for chunked reading by time."""
    path = os.fspath(path)
    if not os.path.exists(path):
        raise EvaedgeError(f"{path}: no such file")
    if _is_hdf5(path):
        from .dsec import DsecReader
        return DsecReader(path)
    raise EvaedgeError(f"{path}: unknown event file format")


def read_events(path: str | os.PathLike) -> EventArray:
    """Read a whole recording into memory (for small files; use open_events for large ones)."""
    with open_events(path) as source:
        return source.read_all()


def _is_hdf5(path: str) -> bool:
    with open(path, "rb") as f:
        return f.read(8) == b"\x89HDF\r\n\x1a\n"
