"""jAER AEDAT 2.0 (`.aedat`, `.dat` of jAER): a `#!AER-DAT2.0` text header (events/jaer.py), then
8-byte big-endian records {int32 address, int32 timestamp µs} (docs.inivation.com, AEDAT 2.0).

The address layout is the chip class's (`# AEChip: ...` in the header, or `--sensor`), as jAER's
extractors read it:
- DVS128 (ch.unizh.ini.jaer.chip.retina.DVS128): x = bits 1-7, y = bits 8-14, bit 0 = 0 for ON;
  bit 15 (sync, external input) or bit 31 set: a special event, skipped. jAER mirrors x
  (x = 127 − raw x).
- DAVIS (eu.seebetter.ini.chips.davis.*: DAVIS240 240×180, DAVIS346 346×260, DAVIS640 640×480):
  y = bits 22-30, x = bits 12-21, polarity bit 11 (1 = ON); bit 31 (APS frame / IMU samples) or
  bit 10 (external input) set: not a DVS event, skipped.
jAER puts (0, 0) in the lower left corner; evaedge, as AEDAT 3.1 / 4.0 and DSEC, in the upper
left: y = height − 1 − jAER y. An event outside the chip's sensor is an error.

Time policy (as Prophesee DAT): the 32-bit time is unwrapped (a step back by more than 2^31 µs is
a roll-over of 2^32 µs); a smaller step back is clamped to the running maximum. A file that ends
inside a record keeps the complete records, with a TruncatedFileWarning.
"""

from __future__ import annotations

import os

import numpy as np

from evaedge.errors import EvaedgeError
from evaedge.events.dat import DatState
from evaedge.events.jaer import Sensor, given_sensor, header_value, read_header_lines, sensor_named
from evaedge.events.scan import Decoded, ScannedSource, byte_blocks, read_exact

MAGIC = b"#!AER-DAT2.0"
BLOCK_BYTES = 8 << 20
RECORD = np.dtype([("addr", ">u4"), ("t", ">u4")])
_WRAP = 1 << 32


TimeState = DatState  # the same bookkeeping of 32-bit microsecond roll-overs as DAT


def unwrap_times(raw: np.ndarray, state: TimeState) -> tuple[np.ndarray, TimeState]:
    """uint32 µs -> int64 µs, roll-overs undone and made non-decreasing (module notes)."""
    raw = raw.astype(np.int64)
    new = state.copy()
    if raw.size == 0:
        return raw, new
    prev = np.concatenate([[state.last_raw if state.last_raw >= 0 else raw[0]], raw[:-1]])
    t = raw + state.offset + np.cumsum(np.where(prev - raw > (1 << 31), _WRAP, 0))
    new.offset, new.last_raw = int(t[-1] - raw[-1]), int(raw[-1])
    t[0] = max(t[0], state.t_us)
    np.maximum.accumulate(t, out=t)
    new.t_us = int(t[-1])
    return t, new


def decode_addresses(addr: np.ndarray, sensor: Sensor) -> tuple[np.ndarray, ...]:
    """(keep mask, x, y in jAER's lower-left frame, p) of 2.0 addresses for `sensor`'s layout."""
    if sensor.layout == "dvs128":
        keep = (addr & 0x80008000) == 0
        x = sensor.width - 1 - ((addr >> 1) & 0x7F).astype(np.int64)
        return keep, x, ((addr >> 8) & 0x7F).astype(np.int64), 1 - (addr & 1)
    keep = (addr & 0x80000400) == 0
    return (keep, ((addr >> 12) & 0x3FF).astype(np.int64), ((addr >> 22) & 0x1FF).astype(np.int64),
            (addr >> 11) & 1)


class Aedat2Reader(ScannedSource):
    """An open AEDAT 2.0 file; `sensor` (--sensor) when the header names no chip class."""

    def __init__(self, path: str | os.PathLike, sensor: str | None = None,
                 block_bytes: int = BLOCK_BYTES):
        self.path = os.fspath(path)
        self.header, self._start = read_header_lines(self.path, MAGIC)
        self.sensor = self._sensor(sensor)
        self.declared_size = (self.sensor.width, self.sensor.height)
        self._block_bytes = block_bytes
        self._index()

    def _sensor(self, name: str | None) -> Sensor:
        if name is not None:
            self.size_origin = "--sensor option"
            return given_sensor(self.path, name)
        chip = header_value(self.header, "AEChip")
        if chip is None:
            raise EvaedgeError(f"{self.path}: AEDAT 2.0 without an '# AEChip:' header line: pass "
                               f"--sensor dvs128|davis240|davis346|davis640 for its address layout")
        sensor = sensor_named(chip)
        if sensor is None:
            raise EvaedgeError(f"{self.path}: AEDAT 2.0 of chip class {chip!r}, whose address "
                               f"layout evaedge does not know: pass --sensor "
                               f"dvs128|davis240|davis346|davis640 if it is one of those")
        self.size_origin = f"AEChip header ({sensor.name})"
        return sensor

    def _scan(self):
        end = os.path.getsize(self.path)
        extra = (end - self._start) % RECORD.itemsize
        if extra:
            end -= extra
            self._warn_truncated(f"ends inside an 8-byte AEDAT 2.0 record ({extra} stray bytes)")
        state = TimeState()
        for offset, data in byte_blocks(self.path, self._start, end, self._block_bytes,
                                        RECORD.itemsize):
            handle = (offset, len(data), state)
            dec, state = self._decode_records(np.frombuffer(data, RECORD), state)
            yield handle, dec

    def _decode(self, handle) -> Decoded:
        offset, nbytes, state = handle
        return self._decode_records(np.frombuffer(read_exact(self.path, offset, nbytes), RECORD),
                                    state)[0]

    def _decode_records(self, records: np.ndarray, state: TimeState) -> tuple[Decoded, TimeState]:
        t, state = unwrap_times(records["t"], state)
        keep, x, y_up, p = decode_addresses(records["addr"], self.sensor)
        x, y_up, p, t = x[keep], y_up[keep], p[keep], t[keep]
        w, h = self.declared_size
        off = (x >= w) | (y_up >= h) | (x < 0)
        if off.any():
            i = int(np.flatnonzero(off)[0])
            raise EvaedgeError(f"{self.path}: event at ({int(x[i])}, {int(y_up[i])}) outside the "
                               f"{w}x{h} {self.sensor.name} sensor ({self.size_origin})")
        return Decoded(x.astype(np.uint16), (h - 1 - y_up).astype(np.uint16), t,
                       p.astype(np.uint8)), state
