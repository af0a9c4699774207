"""Prophesee DAT (`.dat`, Event2D / EventCD): `%` header, 2 bytes (event type, event size = 8),
then 8-byte little-endian records {uint32 t_us, uint32 data} (aestream/faery
`src/dat/decoder.rs`). Version 2: x = data & 0x3FFF, y = (data >> 14) & 0x3FFF, p = data >> 28;
version 1: x = 9 bits, y = 8 bits at bit 9, p = bit 17 (any non-zero value -> 1).

Time policy: the 32-bit time is unwrapped. A step back by more than 2^30 µs is a roll-over: of
2^32 µs when the time before it had reached 2^31 (uint32 writers), else of 2^31 µs (drivers with
a signed 31-bit counter). A smaller step back is clamped to the running maximum (faery does the
same), so time never decreases.
Sensor size: `% Width` / `% Height` (or `% geometry`) when present, else max+1 of the data.
A file that ends inside a record keeps its complete records, with a TruncatedFileWarning.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, replace

import numpy as np

from evaedge.errors import EvaedgeError
from evaedge.fileio import atomic_output
from evaedge.events.array import EventArray
from evaedge.events.prophesee_header import PropheseeHeader, read_header
from evaedge.events.scan import (Decoded, ScannedSource, astuple, byte_blocks, into, native_columns,
                                 read_exact)
from evaedge.native import decoders

BLOCK_BYTES = 8 << 20
_TYPES = {0x00: "Event2D", 0x0C: "EventCD"}
_RECORD = np.dtype([("t", "<u4"), ("data", "<u4")])


@dataclass
class DatState:
    last_raw: int = -1  # raw 32-bit time of the previous record
    offset: int = 0  # µs added by the roll-overs so far
    t_us: int = -1  # running maximum

    def copy(self) -> "DatState":
        return replace(self)


def decode_dat(records: np.ndarray, version: int, state: DatState,
               out: Decoded | None = None) -> tuple[Decoded, DatState]:
    """Decode {t, data} records; with `out` (room for every record) the events are written into
    its head. The native decoder when the library is there, else decode_dat_numpy (the same)."""
    if decoders.available():
        columns, values = decoders.decode_dat(records, version, astuple(state), native_columns(out))
        return Decoded(*columns), DatState(*values)
    dec, new = decode_dat_numpy(records, version, state)
    return into(out, dec), new


def decode_dat_numpy(records: np.ndarray, version: int, state: DatState) -> tuple[Decoded, DatState]:
    """decode_dat in numpy (the fallback without the native library)."""
    raw = records["t"].astype(np.int64)
    data = records["data"]
    new = state.copy()
    if raw.size == 0:
        return Decoded(*(np.zeros(0, d) for d in (np.uint16, np.uint16, np.int64, np.uint8))), new
    prev = np.concatenate([[state.last_raw if state.last_raw >= 0 else raw[0]], raw[:-1]])
    wrap = prev - raw > (1 << 30)
    period = np.where(prev >= (1 << 31), 1 << 32, 1 << 31)
    t = raw + state.offset + np.cumsum(np.where(wrap, period, 0))
    new.offset = int(t[-1] - raw[-1])
    t[0] = max(t[0], state.t_us)
    np.maximum.accumulate(t, out=t)
    new.last_raw, new.t_us = int(raw[-1]), int(t[-1])
    if version >= 2:
        x, y, p = data & 0x3FFF, (data >> 14) & 0x3FFF, (data >> 28) != 0
    else:
        x, y, p = data & 0x1FF, (data >> 9) & 0xFF, ((data >> 17) & 0xF) != 0
    return Decoded(x.astype(np.uint16), y.astype(np.uint16), t, p.astype(np.uint8)), new


class DatReader(ScannedSource):
    """An open Prophesee DAT file; one decoding pass on open builds the time index (keep_all:
    see ScannedSource)."""

    supports_keep_all = True

    def __init__(self, path: str | os.PathLike, block_bytes: int = BLOCK_BYTES,
                 header: PropheseeHeader | None = None, keep_all: bool = False):
        self.path = os.fspath(path)
        self.keep_all = keep_all
        self.header = header or read_header(self.path)
        self.version = self.header.dat_version or 2
        if self.version not in (1, 2):
            raise EvaedgeError(f"{self.path}: DAT version {self.version} not supported (1 or 2)")
        self._start = self.header.length + 2
        self._read_type()
        self.declared_size = self.header.geometry
        self._block_bytes = block_bytes
        self._index()

    def _read_type(self) -> None:
        with open(self.path, "rb") as f:
            f.seek(self.header.length)
            type_size = f.read(2)
        if len(type_size) < 2:
            raise EvaedgeError(f"{self.path}: truncated after the DAT header (no event type)")
        kind, size = type_size
        if kind not in _TYPES or size != 8:
            raise EvaedgeError(f"{self.path}: DAT event type 0x{kind:02X} / size {size} not "
                               f"supported (CD events: type 0x00 or 0x0C, size 8)")
        self.event_type = _TYPES[kind]

    def _scan(self):
        end = os.path.getsize(self.path)
        extra = (end - self._start) % 8
        if extra:
            end -= extra
            self._warn_truncated(f"ends inside an 8-byte DAT record ({extra} stray bytes)")
        state = DatState()
        for offset, data in byte_blocks(self.path, self._start, end, self._block_bytes, 8):
            handle = (offset, len(data), state)
            dec, state = decode_dat(np.frombuffer(data, _RECORD), self.version, state, self._room())
            yield handle, dec

    def _bound(self) -> int:
        return (os.path.getsize(self.path) - self._start) // 8  # every record is an event

    def _decode(self, handle) -> Decoded:
        offset, nbytes, state = handle
        records = np.frombuffer(read_exact(self.path, offset, nbytes), _RECORD)
        return decode_dat(records, self.version, state)[0]


def write_dat(path: str | os.PathLike, events: EventArray, geometry: bool = True) -> None:
    """Write events as a DAT v2 file (CD events; time written modulo 2^32). For tests."""
    lines = ["% Data file containing Event2D events.", "% Version 2"]
    if geometry:
        lines += [f"% Width {events.width}", f"% Height {events.height}"]
    rec = np.empty(len(events), _RECORD)
    rec["t"] = (np.asarray(events.t_us, np.int64) & 0xFFFFFFFF).astype(np.uint32)
    rec["data"] = (np.asarray(events.x, np.uint32) | (np.asarray(events.y, np.uint32) << 14)
                   | (np.asarray(events.p, np.uint32) << 28))
    with atomic_output(path) as tmp, open(tmp, "wb") as f:
        f.write(("\n".join(lines) + "\n").encode("ascii") + bytes([0x00, 8]))
        f.write(rec.tobytes())
