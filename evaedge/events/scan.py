"""Chunked reading for formats that carry no time index (RAW, DAT, AEDAT 4, text, MVSEC).

One pass on open decodes the file block by block (bounded memory) and records, per block, how to
decode it again (byte offset, decoder state at its start) and its time range. `read(t0, t1)` then
decodes only the blocks that overlap [t0, t1). Decoded blocks stay in a small LRU cache, so a small
file is decoded once and `read_all()` costs nothing more.

Opened for the whole file (`keep_all=True`, what `read_events` does, for readers whose
`_bound()` gives an upper bound of the events), the columns of every event are allocated once
and each block is decoded straight into its part: one decode of the file, no copy, memory the
size of the output whatever the file's size, and `read_all()` returns those columns.

The scan also enforces what every reader promises: time never decreases (each decoder carries its
state across blocks and applies its documented policy), and every event lies inside the sensor.
When the format declares the sensor size, an event outside it is an `EvaedgeError`; when it does
not, the size is max+1 of the coordinates seen (or a dataset's known size if the events fit it).
"""

from __future__ import annotations

import warnings
from collections import OrderedDict
from dataclasses import dataclass, fields
from typing import Any, Iterator

import numpy as np

from evaedge.errors import EvaedgeError
from evaedge.events.array import EventArray
from evaedge.events.limits import (MAX_ABS_TIME_US, check_event_times, check_sensor_size,
                                   check_time_order)
from evaedge.events.source import EventSource


# Formats that store float seconds (ECD text, MVSEC): small backward steps are clamped, a step back
# of more than this is an error (a file glued from two recordings, or garbage).
MAX_BACKSTEP_US = 1_000_000


def seconds_to_monotonic_us(t_s: np.ndarray, t_before: int, scanning: bool, path: str,
                            where: str) -> np.ndarray:
    """Float seconds -> int64 µs, made non-decreasing from `t_before` on; when scanning, a step
    back of more than MAX_BACKSTEP_US raises an EvaedgeError naming the file and `where`.
    A time that is not a finite number of seconds within ±2^62 µs is an EvaedgeError too."""
    t_s = np.asarray(t_s)
    if not np.issubdtype(t_s.dtype, np.number) or np.issubdtype(t_s.dtype, np.complexfloating):
        raise EvaedgeError(f"{path}: event times of type {t_s.dtype}, expected numbers ({where})")
    t_scaled = t_s * 1e6
    bad = np.flatnonzero(~(np.abs(t_scaled) <= MAX_ABS_TIME_US))  # also catches NaN
    if bad.size:
        raise EvaedgeError(f"{path}: event time {t_s[bad[0]]!r} s is not a finite time "
                           f"within ±2^62 µs ({where}, event {int(bad[0])})")
    t_raw = np.rint(t_scaled).astype(np.int64)
    t = t_raw.copy()
    if t.size:
        t[0] = max(t[0], t_before)
        np.maximum.accumulate(t, out=t)
        if scanning and int((t - t_raw).max()) > MAX_BACKSTEP_US:
            raise EvaedgeError(f"{path}: event time steps back by more than 1 s ({where})")
    return t

CACHE_BYTES = 256 << 20  # decoded events kept for re-reads (13 bytes per event)


class TruncatedFileWarning(UserWarning):
    """The file ends inside a record; the complete events before it were kept."""


@dataclass
class Block:
    handle: Any  # whatever the reader needs to decode this block again
    t_first_us: int
    t_last_us: int
    count: int
    start: int = 0  # index of its first event in the whole-file columns (keep_all)


def astuple(state) -> tuple:
    """A decoder state dataclass as the tuple of its fields (what the native decoders take)."""
    return tuple(getattr(state, f.name) for f in fields(state))


@dataclass
class Decoded:
    """One decoded block: x, y (uint16), t_us (int64, non-decreasing), p (uint8 0/1)."""
    x: np.ndarray
    y: np.ndarray
    t_us: np.ndarray
    p: np.ndarray

    def __len__(self) -> int:
        return int(self.t_us.size)

    @property
    def nbytes(self) -> int:
        return self.x.nbytes + self.y.nbytes + self.t_us.nbytes + self.p.nbytes

    def head(self, n: int, start: int = 0) -> "Decoded":
        """Events start .. start + n (views)."""
        return Decoded(*(getattr(self, c)[start:start + n] for c in _COLUMNS))


_COLUMNS = ("x", "y", "t_us", "p")


def native_columns(out: Decoded | None):
    """out's columns for a native decoder (None: it allocates its own)."""
    return None if out is None else (out.x, out.y, out.t_us, out.p)


def into(out: Decoded | None, dec: Decoded) -> Decoded:
    """dec written into the head of `out` (the numpy decoders' way to honour an `out`)."""
    if out is None:
        return dec
    n = len(dec)
    for name in _COLUMNS:
        getattr(out, name)[:n] = getattr(dec, name)
    return out.head(n)


def empty_decoded(n: int) -> Decoded:
    return Decoded(np.empty(n, np.uint16), np.empty(n, np.uint16), np.empty(n, np.int64),
                   np.empty(n, np.uint8))


class WholeFile:
    """The columns of a whole-file read, allocated once for an upper bound of the events (pages
    never written cost no memory); blocks are decoded into `room()` and `commit`ted in order."""

    def __init__(self, capacity: int):
        self.columns = empty_decoded(capacity)
        self.n = 0

    def room(self) -> Decoded:
        """Views of the free part, for a decoder's `out`."""
        return self.columns.head(len(self.columns) - self.n, self.n)

    def commit(self, dec: Decoded) -> int:
        """Takes dec as the next events (a decoder wrote them into room(); others are copied);
        returns the index of its first event."""
        start, n = self.n, len(dec)
        if n and dec.t_us.ctypes.data != self.columns.t_us[start:].ctypes.data:
            if n > len(self.columns) - start:
                raise EvaedgeError(f"internal error: {n} events past the bound of the file's events")
            into(self.room(), dec)
        self.n += n
        return start

    def events(self) -> Decoded:
        return self.columns.head(self.n)


class ScannedSource(EventSource):
    """Subclasses set `path`, `declared_size` ((width, height) or None), optionally `known_size`
    (used when the events fit it, e.g. 240×180 for ECD), implement `_scan()` (yield (handle,
    Decoded) in file order, decoding into `self._room()` where they can) and `_decode(handle)`,
    then call `_index()`. Those that implement `_bound()` (an upper bound of the file's events,
    cheap next to a decode) can be opened with keep_all=True (`self.keep_all`)."""

    declared_size: tuple[int, int] | None = None
    known_size: tuple[int, int] | None = None
    size_origin: str = "header"
    supports_keep_all = False  # implements _bound()
    keep_all = False  # the whole file's events in one set of columns (set before _index())
    _whole: WholeFile | None = None

    def _index(self) -> None:
        self._blocks: list[Block] = []
        self._cache: OrderedDict[int, Decoded] = OrderedDict()
        self._cache_bytes = 0
        max_x = max_y = -1
        last_t, seen = None, 0
        if self.declared_size is not None:
            check_sensor_size(self.path, *self.declared_size, self.size_origin)
        self._whole = WholeFile(self._bound()) if self.keep_all else None
        for handle, dec in self._scan():
            if len(dec) == 0:
                continue
            self._check_block(dec, last_t, seen)
            last_t, seen = int(dec.t_us[-1]), seen + len(dec)
            max_x, max_y = max(max_x, int(dec.x.max())), max(max_y, int(dec.y.max()))
            self._check_inside(max_x, max_y)
            self._blocks.append(Block(handle, int(dec.t_us[0]), last_t, len(dec)))
            if self._whole is not None:
                self._blocks[-1].start = self._whole.commit(dec)
            else:
                self._remember(len(self._blocks) - 1, dec)
        if not self._blocks:
            raise EvaedgeError(f"{self.path}: contains no events")
        self._set_size(max_x, max_y)
        self.max_x, self.max_y = max_x, max_y
        self.num_events = sum(b.count for b in self._blocks)
        self.t_start_us = self._blocks[0].t_first_us
        self.t_end_us = self._blocks[-1].t_last_us + 1
        self._firsts = np.array([b.t_first_us for b in self._blocks], np.int64)
        self._lasts = np.array([b.t_last_us for b in self._blocks], np.int64)

    def _check_block(self, dec: Decoded, last_t: int | None, first: int) -> None:
        """Decoders guarantee monotonic time; this guards against a decoder bug or a format that
        stores times as they come (bindump, ROS 2 bags), and names the first offending event."""
        check_event_times(self.path, dec.t_us, first=first)
        check_time_order(self.path, dec.t_us, last_t, first)

    def _check_inside(self, max_x: int, max_y: int) -> None:
        if self.declared_size is None:
            return
        w, h = self.declared_size
        if max_x >= w or max_y >= h:
            raise EvaedgeError(f"{self.path}: events outside the {w}x{h} sensor declared by the "
                               f"{self.size_origin} (max x = {max_x}, max y = {max_y})")

    def _set_size(self, max_x: int, max_y: int) -> None:
        if self.declared_size is not None:  # again: a bag declares it in its first message
            self.width, self.height = check_sensor_size(self.path, *self.declared_size,
                                                        self.size_origin)
        elif self.known_size and max_x < self.known_size[0] and max_y < self.known_size[1]:
            self.width, self.height = self.known_size
            self.size_origin = "format"
        else:
            self.size_origin = "data"
            self.width, self.height = check_sensor_size(self.path, max_x + 1, max_y + 1,
                                                        "event coordinates")

    def given_size(self, width: int, height: int) -> None:
        """--size: replaces a size taken from the data or the format; a declared one must match."""
        if self.size_origin not in ("data", "format"):
            super().given_size(width, height)
            return
        if self.max_x >= width or self.max_y >= height:
            raise EvaedgeError(f"{self.path}: events outside the {width}x{height} sensor given by "
                               f"--size (max x = {self.max_x}, max y = {self.max_y})")
        self.width, self.height, self.size_origin = width, height, "--size option"

    def _remember(self, i: int, dec: Decoded) -> None:
        self._cache[i] = dec
        self._cache.move_to_end(i)
        self._cache_bytes += dec.nbytes
        while self._cache_bytes > CACHE_BYTES and len(self._cache) > 1:
            _, old = self._cache.popitem(last=False)
            self._cache_bytes -= old.nbytes

    def _room(self) -> Decoded | None:
        """Where the scan's next block goes (a decoder's `out`): None unless keep_all."""
        return None if self._whole is None else self._whole.room()

    def _block(self, i: int) -> Decoded:
        if self._whole is not None:
            return self._whole.columns.head(self._blocks[i].count, self._blocks[i].start)
        if i in self._cache:
            self._cache.move_to_end(i)
            return self._cache[i]
        dec = self._decode(self._blocks[i].handle)
        self._remember(i, dec)
        return dec

    def next_time_us(self, t_us: int) -> int | None:
        """Time of the first event at or after t_us (None: none left); decodes at most one block."""
        i = int(np.searchsorted(self._lasts, t_us, side="left"))
        if i == len(self._blocks):
            return None
        if self._blocks[i].t_first_us >= t_us:
            return self._blocks[i].t_first_us
        t = self._block(i).t_us
        return int(t[np.searchsorted(t, t_us, side="left")])

    def read(self, t0_us: int, t1_us: int) -> EventArray:
        """Events with t0 <= t < t1: decodes only the blocks whose time range overlaps (views of
        the whole-file columns when keep_all)."""
        if self._whole is not None:
            ev = self._whole.events()
            a, b = np.searchsorted(ev.t_us, [t0_us, t1_us], side="left")
            return EventArray(ev.x[a:b], ev.y[a:b], ev.t_us[a:b], ev.p[a:b], self.width, self.height)
        lo = int(np.searchsorted(self._lasts, t0_us, side="left"))
        hi = int(np.searchsorted(self._firsts, t1_us, side="left"))
        parts = []
        for i in range(lo, hi):
            dec = self._block(i)
            a, b = np.searchsorted(dec.t_us, [t0_us, t1_us], side="left")
            if b > a:
                parts.append(EventArray(dec.x[a:b], dec.y[a:b], dec.t_us[a:b], dec.p[a:b],
                                        self.width, self.height))
        if len(parts) == 1:
            return parts[0]
        return EventArray.concatenate(parts, self.width, self.height)

    # -- for subclasses -----------------------------------------------------------------------

    def _scan(self) -> Iterator[tuple[Any, Decoded]]:
        raise NotImplementedError

    def _bound(self) -> int:
        """At most how many events the file holds (readers that support keep_all)."""
        raise NotImplementedError

    def _decode(self, handle: Any) -> Decoded:
        raise NotImplementedError

    def _warn_truncated(self, what: str) -> None:
        warnings.warn(f"{self.path}: {what}; the complete events before it were kept",
                      TruncatedFileWarning, stacklevel=4)


def read_exact(path: str, offset: int, nbytes: int) -> bytes:
    with open(path, "rb") as f:
        f.seek(offset)
        data = f.read(nbytes)
    if len(data) != nbytes:
        raise EvaedgeError(f"{path}: file changed while reading (expected {nbytes} bytes at "
                           f"offset {offset})")
    return data


def byte_blocks(path: str, start: int, end: int, block_bytes: int,
                unit: int) -> Iterator[tuple[int, memoryview]]:
    """(offset, bytes) blocks of [start, end), each a whole number of `unit`-byte words. The
    blocks are read into one buffer: each is valid until the next one is asked for (decoders
    copy what they keep), so a scan holds one block's bytes, not two."""
    block_bytes = max(unit, block_bytes - block_bytes % unit)
    # numpy's memory, not a bytearray: large numpy buffers get huge pages (a few page faults
    # instead of one per 4 KiB, which cost as much as the decode)
    buffer = np.empty(min(block_bytes, max(end - start, 0)), np.uint8)
    with open(path, "rb") as f:
        f.seek(start)
        pos = start
        while pos < end:
            n = f.readinto(buffer[:min(block_bytes, end - pos)])
            if not n:
                break
            yield pos, memoryview(buffer[:n])
            pos += n
