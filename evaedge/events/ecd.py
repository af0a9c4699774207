"""Event Camera Dataset (Mueggler et al.) `events.txt`: one event per line, `t x y p`, t in seconds
(9 decimals, µs resolution), polarity 0/1. DAVIS240C: 240×180 when the events
fit, else max+1. Lines starting with `#` at the top are skipped; polarity -1 is read as 0.

Parsed block by block (whole lines) with numpy's C text parser: no per-line Python loop.
t_us = round(t · 10^6). Time that steps back is clamped to the running maximum (a step of more
than 1 s is an error: not one recording). A malformed line is an error naming its line number;
a last line cut short (no newline, too few fields) is dropped with a TruncatedFileWarning.
"""

from __future__ import annotations

import io
import os
import re
import warnings

import numpy as np

from evaedge.errors import EvaedgeError
from evaedge.fileio import atomic_output
from evaedge.events.array import EventArray
from evaedge.events.limits import MAX_SENSOR_SIDE
from evaedge.events.scan import Decoded, ScannedSource, read_exact, seconds_to_monotonic_us

BLOCK_BYTES = 8 << 20
ECD_SIZE = (240, 180)
_LINE = re.compile(rb"^\s*[0-9]+(\.[0-9]+)?([eE][-+]?[0-9]+)?\s+[0-9]+\s+[0-9]+\s+-?[01]\s*$")


def looks_like_ecd(head: bytes) -> bool:
    """True if the first non-comment line of `head` reads `t x y p`."""
    for line in head.splitlines()[:50]:
        if line.strip() and not line.lstrip().startswith(b"#"):
            return bool(_LINE.match(line))
    return False


class EcdReader(ScannedSource):
    """An open ECD events.txt; one parsing pass on open builds the time index."""

    known_size = ECD_SIZE

    def __init__(self, path: str | os.PathLike, block_bytes: int = BLOCK_BYTES):
        self.path = os.fspath(path)
        self._block_bytes = block_bytes
        self._index()

    def _scan(self):
        size = os.path.getsize(self.path)
        pos, line_no, t_max = self._skip_comments(), 1, -1
        with open(self.path, "rb") as f:
            f.seek(pos)
            while pos < size:
                data = f.read(self._block_bytes)
                cut = data.rfind(b"\n") + 1 if pos + len(data) < size else len(data)
                if cut == 0:  # a line longer than a block: read on
                    data += f.readline()
                    cut = len(data)
                f.seek(pos + cut)
                handle = (pos, cut, line_no, t_max)
                dec = self._decode(handle, scanning=True, data=data[:cut])
                t_max = int(dec.t_us[-1]) if len(dec) else t_max
                line_no += data[:cut].count(b"\n")
                pos += cut
                yield handle, dec

    def _skip_comments(self) -> int:
        pos = 0
        with open(self.path, "rb") as f:
            for line in f:
                if line.strip() and not line.lstrip().startswith(b"#"):
                    break
                pos += len(line)
        return pos

    def _decode(self, handle, scanning: bool = False, data: bytes | None = None) -> Decoded:
        pos, nbytes, line_no, t_before = handle
        if data is None:
            data = read_exact(self.path, pos, nbytes)
        values = self._parse(data, line_no, scanning, last=pos + nbytes >= os.path.getsize(self.path))
        t_s, x, y, p = values.T
        self._check_values(values, data, line_no)
        t = seconds_to_monotonic_us(t_s, t_before, scanning, self.path, f"lines {line_no}..")
        return Decoded(x.astype(np.uint16), y.astype(np.uint16), t, (p > 0).astype(np.uint8))

    def _check_values(self, values: np.ndarray, data: bytes, line_no: int) -> None:
        """x, y whole pixels inside the bound, p in {-1, 0, 1}, t finite: else name the line
        (numpy's parser reads 'nan', 'inf', '1e20' and '65536' as numbers)."""
        t_s, x, y, p = values.T
        bad_xy = ~((x >= 0) & (x < MAX_SENSOR_SIDE) & (y >= 0) & (y < MAX_SENSOR_SIDE)
                   & (x == np.floor(x)) & (y == np.floor(y)))
        bad = bad_xy | ~((p == 0) | (p == 1) | (p == -1)) | ~np.isfinite(t_s)
        if bad.any():
            row = int(np.flatnonzero(bad)[0])
            if bad_xy[row]:
                what = f"pixel ({x[row]:g}, {y[row]:g}) is not a whole pixel in 0..{MAX_SENSOR_SIDE - 1}"
            elif np.isfinite(t_s[row]):
                what = f"polarity {p[row]:g} is not 0, 1 or -1"
            else:
                what = f"time {t_s[row]:g} is not a finite number"
            raise EvaedgeError(f"{self.path}: line {line_no + _line_of_row(data, row)}: {what}")

    def _parse(self, data: bytes, line_no: int, scanning: bool, last: bool) -> np.ndarray:
        try:  # numpy's C reader: fastest on the usual single-space lines
            values = np.loadtxt(io.BytesIO(data), dtype=np.float64, delimiter=" ", ndmin=2,
                                comments="#")
            if values.shape[1] == 4 or values.size == 0:
                return values.reshape(-1, 4)
        except ValueError:
            pass  # other spacing, a cut or malformed line: the slower parser says which
        lines = data.count(b"\n") + (0 if data.endswith(b"\n") or not data else 1)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", DeprecationWarning)
                flat = np.fromstring(data, dtype=np.float64, sep=" ")
        except ValueError:  # a token that is not a number
            flat = np.zeros(1)
        whole = flat.size // 4 * 4
        if flat.size == 4 * lines:
            return flat.reshape(-1, 4)
        if last and not data.endswith(b"\n") and flat.size % 4 and whole == 4 * (lines - 1):
            if scanning:
                self._warn_truncated("last line is cut short")
            return flat[:whole].reshape(-1, 4)
        bad = _first_bad_line(data)
        raise EvaedgeError(f"{self.path}: line {line_no + bad} is not 't x y p'")


def _line_of_row(data: bytes, row: int) -> int:
    """Line index (from 0) in `data` of the row-th event line (blank and comment lines skipped)."""
    seen = -1
    for i, line in enumerate(data.split(b"\n")):
        if line.strip() and not line.lstrip().startswith(b"#"):
            seen += 1
            if seen == row:
                return i
    return 0


def _first_bad_line(data: bytes) -> int:
    for i, line in enumerate(data.split(b"\n")):
        if line.strip() and not _LINE.match(line):
            return i
    return 0


def write_ecd(path: str | os.PathLike, events: EventArray) -> None:
    """Write events as an ECD events.txt (t in seconds, 9 decimals). For tests."""
    t = np.asarray(events.t_us, np.int64)
    lines = [f"{ti // 1_000_000}.{ti % 1_000_000:06d}000 {xi} {yi} {pi}\n"
             for ti, xi, yi, pi in zip(t.tolist(), events.x.tolist(), events.y.tolist(),
                                       events.p.tolist())]
    with atomic_output(path) as tmp, open(tmp, "w") as f:
        f.writelines(lines)
