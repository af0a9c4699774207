"""AEDAT 3.1 (cAER / DV; DVS128 Gesture is stored so): a `#!AER-DAT3.1` text header ending in
`#!END-HEADER` (events/jaer.py), then typed event packets, little-endian
(docs.inivation.com, AEDAT 3.1):

    28-byte packet header: int16 eventType, int16 eventSource, int32 eventSize,
        int32 eventTSOffset, int32 eventTSOverflow, int32 eventCapacity, int32 eventNumber,
        int32 eventValid; then eventCapacity × eventSize bytes of events.
    polarity event (type 1, 8 bytes): uint32 data, int32 timestamp; data bit 0 = valid mark,
        bit 1 = polarity (1 = ON), bits 2-16 = y, bits 17-31 = x; (0, 0) in the upper left.
    time: (eventTSOverflow << 31) | timestamp, in µs.

The polarity packets of the first source that has them are read; the other packet types (special,
frames, IMU, ...) and events without the valid mark are skipped. Sensor size: the source's name
(`#Source 1: DVS128` -> 128×128; DAVIS240 / 346 / 640), else max+1 of the events (or --size).
Time policy: a step back inside or between packets (never seen in cAER files) is clamped to the
running maximum. A packet header that declares sizes the file cannot hold is an error; a file that
ends inside a packet keeps the complete packets before it, with a TruncatedFileWarning.
"""

from __future__ import annotations

import os
import struct

import numpy as np

from evaedge.errors import EvaedgeError
from evaedge.events.jaer import read_header_lines, sensor_named
from evaedge.events.scan import Decoded, ScannedSource, read_exact

MAGIC = b"#!AER-DAT3.1"
PACKET_HEADER = struct.Struct("<hhiiiiii")  # 28 bytes
POLARITY_EVENT = 1
EVENT = np.dtype([("data", "<u4"), ("t", "<i4")])
BLOCK_BYTES = 8 << 20  # packets read together up to this many bytes
_SIZE_OF_TYPE = {POLARITY_EVENT: 8}


class Aedat3Reader(ScannedSource):
    """An open AEDAT 3.1 file; one pass on open indexes its polarity packets."""

    def __init__(self, path: str | os.PathLike, block_bytes: int = BLOCK_BYTES):
        self.path = os.fspath(path)
        self.header, self._start = read_header_lines(self.path, MAGIC)
        if not any(line.startswith("!END-HEADER") for line in self.header):
            raise EvaedgeError(f"{self.path}: AEDAT 3.1 header without its '#!END-HEADER' line")
        self._sources = _source_names(self.header)
        self.source_id: int | None = None
        self._block_bytes = block_bytes
        self._index()

    def _packets(self):
        """(offset of the events, eventNumber, eventTSOverflow) of each polarity packet."""
        size = os.path.getsize(self.path)
        pos = self._start
        with open(self.path, "rb") as f:
            while pos < size:
                f.seek(pos)
                head = f.read(PACKET_HEADER.size)
                if len(head) < PACKET_HEADER.size:
                    self._warn_truncated(f"ends inside a packet header at byte {pos}")
                    return
                kind, source, ev_size, _, overflow, capacity, number, _ = PACKET_HEADER.unpack(head)
                body = self._check_packet(pos, kind, ev_size, capacity, number, overflow)
                if pos + PACKET_HEADER.size + body > size:
                    self._warn_truncated(f"ends inside a packet at byte {pos}")
                    return
                if kind == POLARITY_EVENT and number and self._is_events_source(source):
                    yield pos + PACKET_HEADER.size, number, overflow
                pos += PACKET_HEADER.size + body

    def _check_packet(self, pos, kind, ev_size, capacity, number, overflow) -> int:
        """The packet's body size in bytes; an EvaedgeError for a header that cannot be right."""
        where = f"packet at byte {pos}"
        if ev_size <= 0 or capacity < 0 or not 0 <= number <= capacity or overflow < 0:
            raise EvaedgeError(f"{self.path}: {where}: event size {ev_size}, capacity {capacity}, "
                               f"number {number}, overflow {overflow} cannot all hold")
        if kind in _SIZE_OF_TYPE and ev_size != _SIZE_OF_TYPE[kind]:
            raise EvaedgeError(f"{self.path}: {where}: polarity events of {ev_size} bytes "
                               f"(the format's are 8)")
        return ev_size * capacity

    def _is_events_source(self, source: int) -> bool:
        if self.source_id is None:
            self.source_id = source
            sensor = sensor_named(self._sources.get(source, ""))
            if sensor is not None:
                self.declared_size = (sensor.width, sensor.height)
                self.size_origin = f"source header ({sensor.name})"
        return source == self.source_id

    def _scan(self):
        t_before, group, nbytes = -1, [], 0
        for packet in self._packets():
            group.append(packet)
            nbytes += packet[1] * EVENT.itemsize
            if nbytes >= self._block_bytes:
                handle = (tuple(group), t_before)
                dec = self._decode(handle)
                t_before = int(dec.t_us[-1]) if len(dec) else t_before
                yield handle, dec
                group, nbytes = [], 0
        if group:
            handle = (tuple(group), t_before)
            yield handle, self._decode(handle)

    def _decode(self, handle) -> Decoded:
        packets, t_before = handle
        parts = []
        for offset, number, overflow in packets:
            ev = np.frombuffer(read_exact(self.path, offset, number * EVENT.itemsize), EVENT)
            ev = ev[(ev["data"] & 1) == 1]
            t = (np.int64(overflow) << 31) | ev["t"].astype(np.int64)
            parts.append((ev["data"], t))
        data = np.concatenate([d for d, _ in parts]) if parts else np.zeros(0, np.uint32)
        t = np.concatenate([t for _, t in parts]) if parts else np.zeros(0, np.int64)
        if t.size:
            t[0] = max(t[0], t_before)
            np.maximum.accumulate(t, out=t)
        return Decoded(((data >> 17) & 0x7FFF).astype(np.uint16),
                       ((data >> 2) & 0x7FFF).astype(np.uint16), t,
                       ((data >> 1) & 1).astype(np.uint8))


def _source_names(lines: list[str]) -> dict[int, str]:
    """{source id: description} of the `#Source ID: NAME` lines (re-logged `#-Source`: skipped)."""
    names = {}
    for line in lines:
        key, sep, value = line.partition(":")
        if sep and key.startswith("Source ") and key[7:].strip().isdigit():
            names[int(key[7:])] = value.strip()
    return names
