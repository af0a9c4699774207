"""The binary event dump read by the C runtime example (`evaedge convert IN OUT.bin --to bin`).

Layout, all little-endian, no padding between fields of the header:

    offset  size  field
    0       8     magic  b"EVEDGEB1"   (the trailing "1" is the format version)
    8       4     uint32 width         (sensor size in pixels)
    12      4     uint32 height
    16      8     uint64 count         (number of records that follow)
    24      16·count records, each:
                      int64  t_us      (absolute µs, non-decreasing)
                      uint16 x         (0 <= x < width)
                      uint16 y         (0 <= y < height)
                      uint8  p         (0 = OFF, 1 = ON)
                      3 bytes padding  (zero)

A 24-byte header then fixed 16-byte records, so a C reader can mmap the file and walk an array
of `struct { int64_t t_us; uint16_t x, y; uint8_t p, pad[3]; }`. The writer streams records and
patches `count` on close; the file appears atomically.
"""

from __future__ import annotations

import contextlib
import os
import struct

import numpy as np

from evaedge.errors import EvaedgeError
from evaedge.fileio import AtomicOutput
from evaedge.events.array import EventArray
from evaedge.events.limits import first_decrease
from evaedge.events.scan import Decoded, ScannedSource

MAGIC = b"EVEDGEB1"
HEADER = struct.Struct("<8sIIQ")
RECORD = np.dtype([("t_us", "<i8"), ("x", "<u2"), ("y", "<u2"), ("p", "u1"), ("pad", "V3")])
assert HEADER.size == 24 and RECORD.itemsize == 16
BLOCK_RECORDS = 1 << 20


class BinDumpWriter:
    """Streams events into a bindump; `close()` writes the count and renames the file."""

    def __init__(self, path: str | os.PathLike, width: int, height: int):
        self.path = os.fspath(path)
        self.width, self.height = int(width), int(height)
        self.count = 0
        self._last_t = None
        self._output = AtomicOutput(self.path)
        with contextlib.ExitStack() as undo:  # a failure while setting up leaves nothing behind
            undo.callback(self._output.discard)
            with self._output.faults():
                self._file = open(self._output.tmp, "wb")
                undo.callback(self._file.close)
                self._file.write(HEADER.pack(MAGIC, self.width, self.height, 0))
            undo.pop_all()

    def append(self, events: EventArray) -> None:
        n = len(events)
        if n == 0:
            return
        self._check(events)
        rec = np.zeros(n, RECORD)
        rec["t_us"], rec["x"], rec["y"], rec["p"] = events.t_us, events.x, events.y, events.p
        with self._output.faults():
            self._file.write(rec.tobytes())
        self.count += n
        self._last_t = int(events.t_us[-1])

    def _check(self, events: EventArray) -> None:
        x, y, t = np.asarray(events.x), np.asarray(events.y), np.asarray(events.t_us)
        if int(x.max()) >= self.width or int(y.max()) >= self.height or int(x.min()) < 0 \
                or int(y.min()) < 0:
            raise EvaedgeError(f"{self.path}: event coordinates beyond {self.width}x{self.height}")
        if first_decrease(t, self._last_t) is not None:
            raise EvaedgeError(f"{self.path}: events are not in time order")

    def close(self, ok: bool = True) -> None:
        """ok: write the count and rename the file into place; else remove the temporary file."""
        if self._file is None:
            return
        try:
            with self._output.committing(ok), self._file:
                if ok:
                    self._file.seek(0)
                    self._file.write(HEADER.pack(MAGIC, self.width, self.height, self.count))
        finally:
            self._file = None

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close(ok=exc_type is None)


def write_bindump(path: str | os.PathLike, events: EventArray) -> None:
    """Write a whole EventArray as a bindump (atomically)."""
    with BinDumpWriter(path, events.width, events.height) as writer:
        for start in range(0, len(events), BLOCK_RECORDS):
            writer.append(events[start:start + BLOCK_RECORDS])


class BinDumpReader(ScannedSource):
    """Reads a bindump back (round trips, tests); validates size, order and coordinates."""

    def __init__(self, path: str | os.PathLike):
        self.path = os.fspath(path)
        with open(self.path, "rb") as f:
            head = f.read(HEADER.size)
        if len(head) < HEADER.size or not head.startswith(MAGIC):
            raise EvaedgeError(f"{self.path}: not an evaedge bindump (bad magic or header)")
        _, width, height, self._count = HEADER.unpack(head)
        self.declared_size = (width, height)
        size = os.path.getsize(self.path)
        if size != HEADER.size + RECORD.itemsize * self._count:
            raise EvaedgeError(f"{self.path}: {size} bytes, but the header announces "
                               f"{self._count} records ({HEADER.size + 16 * self._count} bytes): "
                               f"truncated or not finished")
        self._index()

    def _scan(self):
        for start in range(0, self._count, BLOCK_RECORDS):
            handle = (start, min(start + BLOCK_RECORDS, self._count))
            yield handle, self._decode(handle)

    def _decode(self, handle) -> Decoded:
        start, stop = handle
        rec = np.fromfile(self.path, RECORD, count=stop - start,
                          offset=HEADER.size + RECORD.itemsize * start)
        if rec.size and (rec["p"].max() > 1):
            raise EvaedgeError(f"{self.path}: polarity outside {{0, 1}}")
        return Decoded(rec["x"].copy(), rec["y"].copy(), rec["t_us"].astype(np.int64),
                       rec["p"].copy())
