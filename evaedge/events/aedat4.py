"""iniVation AEDAT 4.0 (`.aedat4`, DV): the events stream (frames, IMU, triggers are skipped).

Layout (aestream/faery `src/aedat/`): magic `#!AER-DAT4.0\\r\\n`, uint32 L, an
IOHeader flatbuffer (compression enum, file_data_position, XML description naming each stream's
`typeIdentifier`, `sizeX`, `sizeY`); then packets {int32 stream id, uint32 size, payload}
compressed as a whole (LZ4 frame or zstd) up to `file_data_position` (the FileDataTable). A
decompressed EVTS payload is a size-prefixed flatbuffer `EventPacket { elements: [Event] }`,
Event = struct {int64 t (absolute µs), int16 x, int16 y, bool on} (16 bytes).

Decompression uses PyPI `lz4` (LZ4 frame format) and `zstandard` (zstd), core dependencies (small
wheels): no numpy decoder exists for them and both libraries are fast C bindings.
The first EVTS stream is read. Sensor size from `sizeX`/`sizeY` (events outside: error).
Time: packets are in time order in DV files; a backward step inside or between packets (never
seen in DV files) is clamped to the running maximum; a step back of more than 1 s is an error.
A file that ends inside a packet keeps the complete packets, with a TruncatedFileWarning.
"""

from __future__ import annotations

import os
import struct
import xml.etree.ElementTree as ET

import numpy as np

from evaedge.errors import EvaedgeError
from evaedge.events.limits import check_sensor_size, parse_int
from evaedge.events.scan import Decoded, ScannedSource, empty_decoded, into, native_columns, read_exact
from evaedge.native import decoders

MAGIC = b"#!AER-DAT4.0\r\n"
_COMPRESSION = {0: None, 1: "lz4", 2: "lz4", 3: "zstd", 4: "zstd"}
_EVENT = np.dtype([("t", "<i8"), ("x", "<i2"), ("y", "<i2"), ("on", "u1"), ("_pad", "V3")])
_MAX_BACKSTEP_US = 1_000_000
# packets decoded together (one native call, one set of checks per block): DV packets hold ~1000
# events, and the per-packet work in Python is what costs
PACKETS_PER_BLOCK = 64
_COLUMN_TYPES = (("x", np.uint16), ("y", np.uint16), ("t_us", np.int64), ("p", np.uint8))
# a decompressed packet larger than this is corrupt (DV writes packets of a few hundred kB): the
# bound keeps a forged LZ4 / zstd frame from claiming gigabytes
MAX_PACKET_BYTES = 256 << 20


class Aedat4Reader(ScannedSource):
    """An open AEDAT 4.0 file; one pass on open indexes the event packets (keep_all: see
    ScannedSource)."""

    supports_keep_all = True

    def __init__(self, path: str | os.PathLike, keep_all: bool = False):
        self.path = os.fspath(path)
        self.keep_all = keep_all
        self._read_header()
        self._decompress = _decompressor(self.path, self.compression)
        self._index()

    def _read_header(self) -> None:
        with open(self.path, "rb") as f:
            head = f.read(len(MAGIC) + 4)
            if len(head) < len(MAGIC) + 4 or not head.startswith(MAGIC):
                raise EvaedgeError(f"{self.path}: not an AEDAT 4.0 file (bad magic)")
            (length,) = struct.unpack("<I", head[len(MAGIC):])
            if length > os.path.getsize(self.path) - len(head):  # read nothing a header forged
                raise EvaedgeError(f"{self.path}: truncated inside the AEDAT 4.0 header (it "
                                   f"announces {length} bytes)")
            buf = f.read(length)
        if len(buf) < length:
            raise EvaedgeError(f"{self.path}: truncated inside the AEDAT 4.0 header")
        try:
            table = _root_table(buf, 0, self.path)
            code = table.scalar(0, "<i", 0)
            self.file_data_position = table.scalar(1, "<q", -1)
            self.description = table.string(2) or ""
        except (struct.error, EvaedgeError):
            raise EvaedgeError(f"{self.path}: corrupt AEDAT 4.0 header flatbuffer") from None
        if code not in _COMPRESSION:
            raise EvaedgeError(f"{self.path}: unknown AEDAT 4.0 compression code {code}")
        self.compression = _COMPRESSION[code]
        self._data_start = len(MAGIC) + 4 + length
        self.stream_id, self.declared_size = _events_stream(self.description, self.path)
        self.size_origin = "AEDAT 4.0 description (sizeX, sizeY)"

    def _packets(self, warn: bool = True):
        """(offset of payload, size, the compressed payload) of each packet of the events stream,
        in file order (one open file, read in sequence)."""
        end = os.path.getsize(self.path)
        if self.file_data_position > 0:
            if self.file_data_position > end and warn:
                self._warn_truncated("ends before its file data table")
            end = min(end, self.file_data_position)
        with open(self.path, "rb") as f:
            pos = self._data_start
            while pos + 8 <= end:
                f.seek(pos)
                stream, size = struct.unpack("<iI", f.read(8))
                if pos + 8 + size > end:
                    if warn:
                        self._warn_truncated(f"ends inside a packet at byte {pos}")
                    return
                if stream == self.stream_id:
                    yield pos + 8, size, f.read(size)
                pos += 8 + size
            if pos < end and warn:
                self._warn_truncated(f"ends inside a packet header at byte {pos}")

    def _scan(self):
        t_max = -1  # running maximum before each block of packets, kept in its handle
        for batch in _batches(self._packets(), PACKETS_PER_BLOCK):
            handle = ([(offset, size) for offset, size, _ in batch], t_max)
            dec = self._decode_packets([(offset, data) for offset, _, data in batch], t_max, True,
                                       self._room())
            t_max = max(t_max, int(dec.t_us[-1])) if len(dec) else t_max
            yield handle, dec

    def _bound(self) -> int:
        """The events the packets announce: each one's start is decompressed to read its count."""
        total = 0
        for batch in _batches((data for _, _, data in self._packets(warn=False)), PACKETS_PER_BLOCK):
            count = decoders.aedat4_lz4_count(batch, MAX_PACKET_BYTES) if self._native_lz4() else None
            total += count if count is not None else sum(_announced_events(self._decompress, data)
                                                         for data in batch)
        return total

    def _native_lz4(self) -> bool:
        """Whether the native library decompresses this file's packets itself (LZ4, as DV writes)."""
        return self.compression == "lz4" and decoders.available()

    def _payload(self, offset: int, data: bytes) -> bytes:
        try:
            payload = self._decompress(data)
        except EvaedgeError:
            raise
        except Exception as exc:  # lz4 / zstandard raise their own types on corrupt data
            raise EvaedgeError(f"{self.path}: cannot decompress the {self.compression} packet at "
                               f"byte {offset} ({exc})") from None
        if len(payload) > MAX_PACKET_BYTES:
            raise EvaedgeError(f"{self.path}: packet at byte {offset} decompresses to more than "
                               f"{MAX_PACKET_BYTES >> 20} MiB (corrupt)")
        return payload

    def _decode(self, handle) -> Decoded:
        packets, t_before = handle
        return self._decode_packets([(offset, read_exact(self.path, offset, size)) for offset, size in packets],
                                    t_before, False, None)

    def _decode_packets(self, packets: list[tuple[int, bytes]], t_before: int, scanning: bool,
                        out: Decoded | None) -> Decoded:
        """The events of consecutive packets ((offset, compressed bytes) each), times clamped to
        the running maximum from t_before; written into out's head when given."""
        if self._native_lz4():
            dec = self._decode_lz4_native([data for _, data in packets], t_before, scanning, out)
            if dec is not None:
                return dec
        events = [(offset, _event_packet(self._payload(offset, data), self.path, offset))
                  for offset, data in packets]
        if decoders.available():
            structs = np.concatenate([ev.view(np.uint8) for _, ev in events])  # fieldless: a memcpy
            dec = self._decode_native(structs, len(structs) // _EVENT.itemsize, t_before, scanning, out)
            if dec is not None:
                return dec
        # numpy, or a refused event somewhere in these packets: packet by packet names the packet
        parts, t = [], t_before
        for offset, ev in events:
            parts.append(self._decode_numpy(ev, t, scanning, offset))
            t = max(t, int(parts[-1].t_us[-1])) if len(parts[-1]) else t
        return into(out, Decoded(*(np.concatenate([getattr(d, c) for d in parts]) if parts else
                                   np.zeros(0, dt) for c, dt in _COLUMN_TYPES)))

    def _decode_lz4_native(self, packets: list[bytes], t_before: int, scanning: bool,
                           out: Decoded | None) -> Decoded | None:
        """Decompression and decode of LZ4 packets in one C call; None when a packet or an event
        is one for the Python path (which then says what is wrong, naming the packet)."""
        if out is None:
            n = decoders.aedat4_lz4_count(packets, MAX_PACKET_BYTES)
            if n is None:
                return None
            out = empty_decoded(n)
        got = decoders.decode_aedat4_lz4(packets, t_before, MAX_PACKET_BYTES, native_columns(out))
        if got is None:
            return None
        columns, report = got
        return self._checked(Decoded(*columns), report, scanning)

    def _checked(self, dec: Decoded, report, scanning: bool) -> Decoded | None:
        """dec, unless the native report shows an event the Python path must refuse (None)."""
        if scanning and report.max_back_us > _MAX_BACKSTEP_US:
            self._refuse_backstep(report.max_back_us)
        if len(dec) and (min(report.min_x, report.min_y) < 0 or report.max_on > 1):
            return None
        return dec

    def _decode_native(self, structs: np.ndarray, n: int, t_before: int, scanning: bool,
                       out: Decoded | None) -> Decoded | None:
        """One C pass over the packets' n events (their structs' bytes); None when some event is
        refused (the numpy path then finds it and says which packet)."""
        columns, report = decoders.decode_aedat4(structs, n, t_before, native_columns(out))
        return self._checked(Decoded(*columns), report, scanning)

    def _decode_numpy(self, ev: np.ndarray, t_before: int, scanning: bool, offset: int) -> Decoded:
        t = ev["t"].astype(np.int64)
        if t.size:
            t[0] = max(t[0], t_before)
            np.maximum.accumulate(t, out=t)
            if scanning:
                self._check_backstep(ev["t"], t)
        x, y = ev["x"], ev["y"]
        if x.size and (int(x.min()) < 0 or int(y.min()) < 0):
            self._refuse_negative(offset)
        on = ev["on"]
        if on.size and int(on.max()) > 1:
            self._refuse_polarity(int(on.max()), offset)
        return Decoded(x.astype(np.uint16), y.astype(np.uint16), t, on.astype(np.uint8))

    def _check_backstep(self, raw: np.ndarray, t: np.ndarray) -> None:
        """Clamping a few µs is a recovery; a jump back of more than 1 s is not one recording."""
        back = int((t - raw).max())
        if back > _MAX_BACKSTEP_US:
            self._refuse_backstep(back)

    def _refuse_backstep(self, back: int):
        raise EvaedgeError(f"{self.path}: event time steps back by {back} µs "
                           f"(more than 1 s: not one recording?)")

    def _refuse_negative(self, offset: int):
        raise EvaedgeError(f"{self.path}: negative event coordinate in the packet at byte {offset}")

    def _refuse_polarity(self, value: int, offset: int):
        raise EvaedgeError(f"{self.path}: polarity byte {value} (not 0 or 1) in the packet at byte "
                           f"{offset}")


class _Table:
    """A flatbuffer table: fields read through its vtable."""

    def __init__(self, buf: bytes, pos: int, path: str):
        self.buf, self.pos, self.path = buf, pos, path
        try:
            (soff,) = struct.unpack_from("<i", buf, pos)
            self.vt = pos - soff
            self.vt_size, _ = struct.unpack_from("<HH", buf, self.vt)
        except struct.error:
            raise EvaedgeError(f"{path}: corrupt AEDAT 4.0 flatbuffer") from None

    def field(self, i: int) -> int:
        """Absolute position of field i, or 0 if absent."""
        if 4 + 2 * i + 2 > self.vt_size:
            return 0
        (off,) = struct.unpack_from("<H", self.buf, self.vt + 4 + 2 * i)
        return self.pos + off if off else 0

    def scalar(self, i: int, fmt: str, default):
        at = self.field(i)
        return struct.unpack_from(fmt, self.buf, at)[0] if at else default

    def indirect(self, i: int) -> int:
        at = self.field(i)
        return at + struct.unpack_from("<I", self.buf, at)[0] if at else 0

    def string(self, i: int) -> str | None:
        at = self.indirect(i)
        if not at:
            return None
        (n,) = struct.unpack_from("<I", self.buf, at)
        return self.buf[at + 4:at + 4 + n].decode("utf-8", "replace")


def _root_table(buf: bytes, start: int, path: str) -> _Table:
    try:
        (root,) = struct.unpack_from("<I", buf, start)
    except struct.error:
        raise EvaedgeError(f"{path}: corrupt AEDAT 4.0 flatbuffer (too short)") from None
    return _Table(buf, start + root, path)


def _event_packet(payload: bytes, path: str, offset: int) -> np.ndarray:
    """The Event structs of a size-prefixed EVTS flatbuffer (a zero-copy view)."""
    if len(payload) < 12 or payload[8:12] != b"EVTS":
        raise EvaedgeError(f"{path}: packet at byte {offset} of the events stream is not an "
                           f"EventPacket (identifier {payload[8:12]!r})")
    try:
        vec, n = _event_vector(payload, path)
        return np.frombuffer(payload, _EVENT, count=n, offset=vec + 4) if vec else np.zeros(0, _EVENT)
    except (struct.error, ValueError, EvaedgeError):
        raise EvaedgeError(f"{path}: corrupt EventPacket at byte {offset}") from None


_FIRST_OUTPUT = 1 << 20  # lz4's output buffer to start with: a 256 MiB one per packet costs more


def _lz4_frame(frame, data: bytes, limit: int) -> bytes:
    """An LZ4 frame's first `limit` bytes (the buffer doubles as needed up to the limit)."""
    d = frame.LZ4FrameDecompressor()
    out = d.decompress(data, max_length=min(limit, _FIRST_OUTPUT))
    parts, total = [out], len(out)
    while not d.eof and not d.needs_input and total < limit:
        more = d.decompress(b"", max_length=min(limit - total, total))
        if not more:
            break
        parts.append(more)
        total += len(more)
    return out if len(parts) == 1 else b"".join(parts)


def _batches(items, size: int):
    """Lists of up to `size` consecutive items."""
    batch = []
    for item in items:
        batch.append(item)
        if len(batch) == size:
            yield batch
            batch = []
    if batch:
        yield batch


def _event_vector(payload: bytes, path: str) -> tuple[int, int]:
    """(position, length) of an EventPacket's elements vector; (0, 0) when it has none."""
    vec = _root_table(payload, 4, path).indirect(0)
    return (vec, struct.unpack_from("<I", payload, vec)[0]) if vec else (0, 0)


_HEAD_BYTES = 64  # a DV packet's flatbuffer header and vector length lie in its first bytes


def _announced_events(decompress, data: bytes) -> int:
    """The events a packet announces (its vector's length), read from the start of its payload;
    0 when that fails (decoding the packet then says what is wrong with it)."""
    for limit in (_HEAD_BYTES, MAX_PACKET_BYTES + 1):
        try:
            return _event_vector(decompress(data, limit), "")[1]
        except Exception:  # too short a head (read more), or a corrupt packet
            continue
    return 0


def _events_stream(description: str, path: str) -> tuple[int, tuple[int, int] | None]:
    """Stream id and (sizeX, sizeY) of the first EVTS stream in the XML description."""
    try:
        root = ET.fromstring(description.strip("\x00 \n"))
    except (ET.ParseError, ValueError) as exc:
        raise EvaedgeError(f"{path}: unreadable AEDAT 4.0 description ({exc})") from None
    streams = []
    for node in root.iter("node"):
        attrs = {a.get("key"): a.text for a in node.iter("attr")}
        name = node.get("name", "")
        if attrs.get("typeIdentifier") == "EVTS" and name.isascii() and name.isdigit():
            size = None
            if attrs.get("sizeX") and attrs.get("sizeY"):
                size = check_sensor_size(path, parse_int(path, attrs["sizeX"], "sizeX"),
                                         parse_int(path, attrs["sizeY"], "sizeY"),
                                         "AEDAT 4.0 description (sizeX, sizeY)")
            streams.append((int(name), size))
    if not streams:
        raise EvaedgeError(f"{path}: AEDAT 4.0 file without an events (EVTS) stream")
    return min(streams)


def _decompressor(path: str, kind: str | None):
    """decompress(data, limit): at most `limit` bytes of the packet's payload."""
    if kind is None:
        return lambda data, limit=None: data
    try:  # lazy: only the codec a file uses loads, and a missing one is a clear error
        if kind == "lz4":
            import lz4.frame
            return lambda data, limit=MAX_PACKET_BYTES + 1: _lz4_frame(lz4.frame, data, limit)
        import zstandard
        return lambda data, limit=MAX_PACKET_BYTES + 1: zstandard.ZstdDecompressor().stream_reader(
            data).read(limit)
    except ImportError:
        lib = "lz4" if kind == "lz4" else "zstandard"
        raise EvaedgeError(f"{path}: AEDAT 4.0 {kind.upper()} packets need the '{lib}' package, a "
                           f"dependency of evaedge missing here: pip install {lib}") from None
