"""Prophesee RAW files (`.raw`): `%` header, then EVT 2.0 (uint32) or EVT 3.0 (uint16) words.

Sensor size: the header's geometry (`% format ...;width=;height=` or `% geometry WxH`), else the
size implied by `% plugin_name` (gen3 -> 640×480, gen4/gen41/imx636 -> 1280×720), else max+1 of the
coordinates. An event outside a declared size is an error (the header or the data is wrong).
Time: see the policies in evt2.py / evt3.py; `% t0` (faery) is added when present.
A file that ends inside a word (a recording cut short) keeps its complete words, with a
TruncatedFileWarning.
"""

from __future__ import annotations

import os

import numpy as np

from evaedge.errors import EvaedgeError
from evaedge.fileio import atomic_output
from evaedge.events.array import EventArray
from evaedge.events.evt2 import Evt2State, decode_evt2, encode_evt2
from evaedge.events.evt3 import Evt3State, decode_evt3, evt3_bound
from evaedge.events.evt3_encoder import encode_evt3
from evaedge.events.prophesee_header import PropheseeHeader, read_header
from evaedge.events.scan import Decoded, ScannedSource, byte_blocks, read_exact

BLOCK_BYTES = 8 << 20
_CODECS = {"2.0": (4, "<u4", decode_evt2, Evt2State), "3.0": (2, "<u2", decode_evt3, Evt3State)}


class RawReader(ScannedSource):
    """An open Prophesee RAW file; one decoding pass on open builds the time index (keep_all:
    see ScannedSource)."""

    supports_keep_all = True

    def __init__(self, path: str | os.PathLike, block_bytes: int = BLOCK_BYTES,
                 header: PropheseeHeader | None = None, keep_all: bool = False):
        self.path = os.fspath(path)
        self.keep_all = keep_all
        self.header = header or read_header(self.path)
        self.version = self.header.evt_version
        if self.version not in _CODECS:
            found = f"'evt {self.version}'" if self.version else \
                "an empty '% evt' line" if self.version == "" else "no '% evt' / '% format' line"
            raise EvaedgeError(f"{self.path}: Prophesee RAW header with {found}; "
                               f"supported: EVT 2.0, EVT 3.0")
        self._unit, self._dtype, self._decoder, state_type = _CODECS[self.version]
        self._state0 = state_type()
        self._set_declared_size()
        self._t0 = self.header.t0_us(self.path)
        self._block_bytes = block_bytes
        self.dropped_events = 0
        self._index()

    def _set_declared_size(self) -> None:
        self.declared_size = self.header.geometry
        self.size_origin = "header"
        if self.declared_size is None:
            self.declared_size = self.header.plugin_geometry
            self.size_origin = f"plugin name '{self.header.keys.get('plugin_name')}'"

    def _payload_end(self) -> int:
        """End of the last whole word (a file cut inside a word keeps its complete words)."""
        end = os.path.getsize(self.path)
        return end - (end - self.header.length) % self._unit

    def _scan(self):
        end = self._payload_end()
        if end != os.path.getsize(self.path):
            self._warn_truncated(f"ends inside an EVT {self.version} word "
                                 f"({os.path.getsize(self.path) - end} stray bytes)")
        state = self._state0
        for offset, data in byte_blocks(self.path, self.header.length, end, self._block_bytes,
                                        self._unit):
            handle = (offset, len(data), state)
            dec, state = self._decoder(np.frombuffer(data, self._dtype), state, self._room())
            yield handle, self._shift(dec)
        self.dropped_events = state.dropped

    def _bound(self) -> int:
        words = (self._payload_end() - self.header.length) // self._unit
        if self.version == "2.0":
            return words  # one CD event per word at most
        return sum(evt3_bound(np.frombuffer(data, self._dtype)) for _, data in
                   byte_blocks(self.path, self.header.length, self._payload_end(), self._block_bytes,
                               self._unit))

    def _decode(self, handle) -> Decoded:
        offset, nbytes, state = handle
        data = read_exact(self.path, offset, nbytes)
        return self._shift(self._decoder(np.frombuffer(data, self._dtype), state)[0])

    def _shift(self, dec: Decoded) -> Decoded:
        if self._t0:
            dec.t_us += self._t0  # in place: the block may be a part of the whole-file columns
        return dec


def write_raw(path: str | os.PathLike, events: EventArray, evt: str = "3.0",
              plugin_name: str | None = None, geometry: bool = True) -> None:
    """Write events as a Prophesee RAW file (for tests, benchmarks and synthetic EVT 3 data)."""
    encode = {"2.0": encode_evt2, "3.0": encode_evt3}[evt]
    lines = ["% Date 2026-01-01 00:00:00", f"% evt {evt}"]
    if geometry:
        lines.append(f"% format EVT{evt[0]};height={events.height};width={events.width}")
    if plugin_name:
        lines.append(f"% plugin_name {plugin_name}")
    words = encode(events.t_us, events.x, events.y, events.p)
    with atomic_output(path) as tmp, open(tmp, "wb") as f:
        f.write(("\n".join(lines) + "\n% end\n").encode("ascii"))
        f.write(words.tobytes())
