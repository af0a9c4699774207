"""Event Stream (`.es`, neuromorphic-paris/event_stream, written by loris, faery and the
neuromorphic drivers), version 2.x, DVS and ATIS streams.

Header: `Event Stream` (12 bytes), version major, minor, patch (major 2), the stream type
(1 DVS, 2 ATIS; 0 generic, 3 display and 4 color are refused), then width and height (uint16 LE).
The events follow as a byte state machine. In the idle state a byte is either a one-byte token or
the first byte of a 5-byte event {byte 0, x uint16 LE, y uint16 LE}:
- DVS: 0xFF overflow (+127 µs), 0xFE reset; byte 0 = t[6:0] << 1 | is_increase.
- ATIS: 0xFC reset, 0xFD..0xFF overflow (+63 µs × the low two bits); byte 0 = t[5:0] << 2 |
  polarity << 1 | is_tc. Threshold crossings (is_tc = 1, exposure measurements) are not change
  events: their time counts, the events are dropped; polarity is that of the change event.
t is the time since the previous event (the first counts from 0), so time never decreases. Event
Stream counts y from the bottom row (faery turns it over on reading, and so does evaedge): y =
height - 1 - stored y. An event outside the declared sensor is an error. A file that ends inside
an event keeps the complete events before it, with a TruncatedFileWarning.

Decoding is vectorised: which bytes are read in the idle state (token starts) depends on every
token before them, but only through the phase (position mod 5) of the token starts between two
one-byte tokens. A byte that can be a one-byte token is one exactly when its position has the
current phase, and it then moves the phase to its position + 1: a 5-state machine over those bytes
only, run by _phase_machine in O(n) numpy work and about 3·sqrt(n) Python steps (a long run of
overflow bytes, a silence in the recording, enters it with nine bytes at most).
"""

from __future__ import annotations

import math
import os
import struct
from dataclasses import dataclass

import numpy as np

from evaedge.errors import EvaedgeError
from evaedge.events.scan import Decoded, ScannedSource, into, read_exact

MAGIC = b"Event Stream"
HEADER_BYTES = 20  # magic, version (3), type, width, height
BLOCK_BYTES = 8 << 20
EVENT_BYTES = 5
_OTHER_TYPES = {0: "generic", 3: "display", 4: "color"}


@dataclass(frozen=True)
class Layout:
    """How one stream type packs its idle-state bytes."""
    name: str
    first_token: int  # bytes >= this are one-byte tokens in the idle state
    delta_shift: int  # byte 0 >> delta_shift = µs since the previous event
    overflow_us: np.ndarray  # µs added by each one-byte token value (256 entries)


def _overflow_table(values: dict[int, int]) -> np.ndarray:
    table = np.zeros(256, np.int64)
    for byte, us in values.items():
        table[byte] = us
    return table


DVS = Layout("DVS", 0xFE, 1, _overflow_table({0xFF: 127}))
ATIS = Layout("ATIS", 0xFC, 2, _overflow_table({0xFD: 63, 0xFE: 126, 0xFF: 189}))
LAYOUTS = {1: DVS, 2: ATIS}


def read_es_header(path: str) -> tuple[tuple[int, int, int], Layout, int, int]:
    """(version, layout, width, height) of an Event Stream file; EvaedgeError otherwise."""
    with open(path, "rb") as f:
        head = f.read(HEADER_BYTES)
    if not head.startswith(MAGIC):
        raise EvaedgeError(f"{path}: not an Event Stream file (no 'Event Stream' signature)")
    if len(head) < 16:
        raise EvaedgeError(f"{path}: truncated inside the Event Stream header "
                           f"({len(head)} of {HEADER_BYTES} bytes)")
    major, minor, patch, kind = head[12:16]
    if major != 2:
        raise EvaedgeError(f"{path}: Event Stream version {major}.{minor}.{patch} is not "
                           f"supported (2.x)")
    if kind not in LAYOUTS:
        what = f"{_OTHER_TYPES[kind]} events" if kind in _OTHER_TYPES else f"type {kind}"
        raise EvaedgeError(f"{path}: Event Stream of {what} is not supported (DVS and ATIS "
                           f"events are)")
    if len(head) < HEADER_BYTES:
        raise EvaedgeError(f"{path}: truncated inside the Event Stream header "
                           f"({len(head)} of {HEADER_BYTES} bytes)")
    width, height = struct.unpack("<HH", head[16:20])
    return (major, minor, patch), LAYOUTS[kind], width, height


def _idle_tokens(maybe: np.ndarray) -> np.ndarray:
    """Which of the possible one-byte tokens (their positions `maybe`, in order; the first token
    starts at position 0) are read in the idle state: the module notes' 5-state machine.
    In a run of k consecutive such bytes the machine is caught by the fifth at the latest and
    then takes every one: only the first five and the last (k - 5) % 5 of a run go through it."""
    m = maybe.size
    idle = np.ones(m, bool)
    if m == 0:
        return idle
    run_start = np.flatnonzero(np.concatenate([[True], np.diff(maybe) != 1]))
    run_length = np.diff(np.append(run_start, m))
    offset = np.arange(m) - np.repeat(run_start, run_length)
    left = np.repeat(run_length, run_length) - 1 - offset
    machine = (offset < 5) | (left < (np.repeat(run_length, run_length) - 5) % 5)
    idle[machine] = _phase_machine((maybe[machine] % EVENT_BYTES).astype(np.int8))
    return idle


def _phase_machine(residue: np.ndarray) -> np.ndarray:
    """Where phase == residue (phase from 0, then residue + 1 at each hit): the hits. The sequence
    is cut into rows of L; each row's map of the 5 phases is composed column by column for all
    rows at once, the rows' starting phases follow in one pass over the rows, then each row is
    run from its own."""
    m = residue.size
    if m == 0:
        return np.zeros(0, bool)
    cols = math.isqrt(m) + 1
    rows = -(-m // cols)
    grid = np.full(rows * cols, 5, np.int8)  # 5: padding, never a phase
    grid[:m] = residue
    grid = grid.reshape(rows, cols)
    after = (grid + 1) % 5
    phase = np.broadcast_to(np.arange(5, dtype=np.int8), (rows, 5)).copy()
    for j in range(cols):  # each row's map: phase at its start -> phase at its end
        phase = np.where(phase == grid[:, j:j + 1], after[:, j:j + 1], phase)
    starts, now = [], 0
    for row in phase.tolist():
        starts.append(now)
        now = row[now]
    now = np.array(starts, np.int8)
    hits = np.empty((rows, cols), bool)
    for j in range(cols):
        hit = now == grid[:, j]
        hits[:, j] = hit
        now = np.where(hit, after[:, j], now)
    return hits.reshape(-1)[:m]


@dataclass
class Tokens:
    """One decoded run of whole tokens: every event (threshold crossings included), the bytes
    taken (a cut event at the end is left for the next block) and the time after them."""
    x: np.ndarray
    y: np.ndarray
    t_us: np.ndarray
    byte0: np.ndarray
    at: np.ndarray  # position of each event in the block
    used: int
    t_after_us: int


def decode_tokens(data: np.ndarray, layout: Layout, t_before_us: int) -> Tokens:
    """Decode `data` (uint8, starting at a token in the idle state) after time t_before_us."""
    n = data.size
    maybe = np.flatnonzero(data >= layout.first_token)
    tokens = maybe[_idle_tokens(maybe)]
    # between one-byte tokens: whole events from each segment's start
    seg_start = np.concatenate([[0], tokens + 1])
    seg_end = np.concatenate([tokens, [n]])
    counts = (seg_end - seg_start) // EVENT_BYTES
    used = n - int(seg_end[-1] - seg_start[-1]) % EVENT_BYTES
    total = int(counts.sum())
    seg = np.repeat(np.arange(counts.size), counts)
    first = np.cumsum(counts) - counts
    at = seg_start[seg] + EVENT_BYTES * (np.arange(total) - first[seg])
    overflow = layout.overflow_us[data[tokens]]
    before = np.concatenate([[0], np.cumsum(overflow)])
    byte0 = data[at]
    delta = (byte0 >> layout.delta_shift).astype(np.int64)
    t = t_before_us + before[seg] + np.cumsum(delta)
    x = data[at + 1].astype(np.uint16) | (data[at + 2].astype(np.uint16) << 8)
    y = data[at + 3].astype(np.uint16) | (data[at + 4].astype(np.uint16) << 8)
    t_after = t_before_us + int(before[-1]) + int(delta.sum())
    return Tokens(x, y, t, byte0, at, used, t_after)


class EventStreamReader(ScannedSource):
    """An open Event Stream file (DVS or ATIS); one decoding pass on open builds the time index
    (keep_all: see ScannedSource)."""

    supports_keep_all = True

    def __init__(self, path: str | os.PathLike, block_bytes: int = BLOCK_BYTES,
                 keep_all: bool = False):
        self.path = os.fspath(path)
        self.keep_all = keep_all
        self.version, self.layout, width, height = read_es_header(self.path)
        self.declared_size = (width, height)
        self._block_bytes = max(EVENT_BYTES, block_bytes)
        self._index()

    def _scan(self):
        size = os.path.getsize(self.path)
        pos, t = HEADER_BYTES, 0
        buffer = np.empty(min(self._block_bytes, max(size - pos, 0)), np.uint8)
        with open(self.path, "rb") as f:
            while pos < size:
                f.seek(pos)
                n = f.readinto(buffer[:min(buffer.size, size - pos)])
                if not n:
                    break
                block = decode_tokens(buffer[:n], self.layout, t)
                yield (pos, block.used, t), self._events(block, pos, self._room())
                if pos + n >= size or block.used == 0:
                    if block.used < n:
                        self._warn_truncated(f"ends inside a {EVENT_BYTES}-byte {self.layout.name} "
                                             f"event ({n - block.used} stray bytes)")
                    break
                pos, t = pos + block.used, block.t_after_us

    def _bound(self) -> int:
        return max(os.path.getsize(self.path) - HEADER_BYTES, 0) // EVENT_BYTES

    def _decode(self, handle) -> Decoded:
        pos, nbytes, t = handle
        data = np.frombuffer(read_exact(self.path, pos, nbytes), np.uint8)
        return self._events(decode_tokens(data, self.layout, t), pos)

    def _events(self, block: Tokens, pos: int, out: Decoded | None = None) -> Decoded:
        """The change events of `block` (checked against the sensor), into `out` when given."""
        w, h = self.declared_size
        off = (block.x >= w) | (block.y >= h)
        if off.any():
            i = int(np.flatnonzero(off)[0])
            raise EvaedgeError(f"{self.path}: event at byte {pos + int(block.at[i])}: pixel "
                               f"({int(block.x[i])}, {int(block.y[i])}) (y from the bottom row, as "
                               f"stored) is outside the {w}x{h} sensor declared by the header")
        y = (h - 1 - block.y).astype(np.uint16)  # stored from the bottom row
        if self.layout is ATIS:
            keep = (block.byte0 & 1) == 0  # is_tc == 0: a change event
            dec = Decoded(block.x[keep], y[keep], block.t_us[keep], (block.byte0[keep] >> 1) & 1)
        else:
            dec = Decoded(block.x, y, block.t_us, block.byte0 & 1)
        return into(out, dec)
