"""Prophesee EVT 3.0: the decoder (native, or vectorised numpy; the encoder for tests is
evt3_encoder.py).

16-bit little-endian words, type = w >> 12 (aestream/faery, expelliarmus,
event_camera_codecs): 0x0 ADDR_Y (y = bits 10-0), 0x2 ADDR_X (x = bits 10-0, p = bit 11, one event),
0x3 VECT_BASE_X (base x, p = bit 11), 0x4 VECT_12 / 0x5 VECT_8 (mask of events at base+0.., then
base += 12 / 8), 0x6 TIME_LOW (t bits 11-0), 0x8 TIME_HIGH (t bits 23-12), others ignored.

The native decoder (runtime/src/decode.c) is a state machine over the words; the numpy one,
the fallback without the native library, gives the same events. It is stateful but has no
per-event Python loop, and makes few passes over the words
(numpy's cumulative sums and boolean masks are slow; flatnonzero, take and repeat are not):
- the words split into ADDR_X..VECT_8 words and control words (the others). Time and row are
  forward fills over the control words only: the time after the first k control words is a
  repeat over the runs between TIME_* words; the row is the ADDR_Y at index k minus that count
  (or, when ignored word types sit in between, a repeat over the runs between ADDR_Y words). An
  event word's k is its position minus its rank among the ADDR_X..VECT_8 words.
- vector bases, on the VECT_BASE_X / vector words only: the last VECT_BASE_X plus a cumulative
  sum of the 12 / 8 steps since (position minus rank counts the bases before a vector).
- events, in stream order. Mostly ADDR_X (sparse, `_events_by_repeat`): the word of each event
  is a repeat of the words by their event counts (popcount table), x / p / k are taken from it,
  then the vectors' events, found by unpacking their masks 16 bits each, are overwritten.
  Mostly vectors (dense, `_events_by_bits`): the unpacked masks of all ADDR_X / vector words
  (an ADDR_X is bit 0) give every event's word and x offset at once.
- the events with an unknown time, row or column (see below) all lie in a short prefix of the
  block's events: it is compacted in place and the columns returned are views past it.

Time policy (the EVT 3.0 timestamp trap), as faery: time never decreases and
follows the TIME_HIGH words.
- Each TIME_HIGH / TIME_LOW word proposes a time; the current time is the running maximum of the
  proposals. A TIME_LOW that steps back by a few µs therefore keeps the previous time (faery) —
  not the stepped-back value (event_camera_codecs) and not +4096 µs (expelliarmus, which inflates
  time). TIME_HIGH proposes (high << 12), i.e. it resets the low bits when it advances.
- A repeated TIME_HIGH (keep-alive) proposes a time not above the current one: no effect.
- 2^24 µs wrap: a TIME_HIGH more than half its range (2048) below the previous TIME_HIGH word is a
  roll-over (+2^24 µs); a smaller decrease is a glitch, ignored (the running maximum of the
  unwrapped TIME_HIGH values is used, as faery ignores backward TIME_HIGH steps).
- Events before the first TIME_HIGH (no time), the first ADDR_Y (no row) or, for vectors, the
  first VECT_BASE_X (no column) are dropped and counted in `dropped`.
The state carries across blocks, so decoding a file in pieces gives the same events.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from evaedge.events.scan import Decoded, astuple, into, native_columns
from evaedge.native import decoders

_HALF_HIGH = 1 << 11
# unpack vector bits for all events once the vectors' events outnumber ADDR_X words this much
# (the measured crossover, real events mixed with synthetic edges: 1.1-1.5)
_BITS_RATIO = 1.25
ADDR_Y, ADDR_X, VECT_BASE_X, VECT_12, VECT_8, TIME_LOW, TIME_HIGH = 0x0, 0x2, 0x3, 0x4, 0x5, 0x6, 0x8


@dataclass(frozen=True)
class Evt3State:
    """What the decoder carries from one block of words to the next (-1: not seen yet)."""
    y: int = -1
    base_x: int = -1  # next vector base (after the steps of the vectors seen)
    pol: int = -1  # polarity of the last VECT_BASE_X
    last_high: int = -1  # raw 12-bit value of the last TIME_HIGH word
    wraps: int = 0  # 2^24 µs roll-overs
    high: int = -1  # running maximum of the unwrapped TIME_HIGH values (units of 4096 µs)
    t_us: int = -1  # running maximum of the time proposals
    dropped: int = 0

    def copy(self) -> "Evt3State":
        return replace(self)


# a helper's state changes: {Evt3State field: new value}; decode_evt3 applies them all at once
Changes = dict[str, int]


def decode_evt3(words: np.ndarray, state: Evt3State,
                out: Decoded | None = None) -> tuple[Decoded, Evt3State]:
    """Decode uint16 words; returns the CD events and the state after the last word. With `out`
    (columns with room for evt3_bound(words) events) the events are written into its head. The
    native decoder when the library is there, else decode_evt3_numpy (the same events)."""
    if decoders.available():
        columns, values = decoders.decode_evt3(words, astuple(state), native_columns(out))
        return Decoded(*columns), Evt3State(*values)
    dec, new = decode_evt3_numpy(words, state)
    return into(out, dec), new


def evt3_bound(words: np.ndarray) -> int:
    """How many CD events the words hold at most (ADDR_X words plus the vectors' set bits)."""
    if decoders.available():
        return decoders.evt3_bound(words)
    w = np.asarray(words, dtype="<u2")
    kind = w >> 12
    masks = w[kind == VECT_12] & 0xFFF, w[kind == VECT_8] & 0xFF
    return int(np.count_nonzero(kind == ADDR_X) + sum(int(_POPCOUNT[m].sum()) for m in masks))


def decode_evt3_numpy(words: np.ndarray, state: Evt3State) -> tuple[Decoded, Evt3State]:
    """decode_evt3 in numpy (the fallback without the native library)."""
    w = np.asarray(words, dtype="<u2")
    # the address words (ADDR_X, VECT_BASE_X, VECT_12, VECT_8; uint16: smaller types wrap round)
    # vs the control words (all others)
    is_address = (w - (ADDR_X << 12)) < ((VECT_8 + 1 - ADDR_X) << 12)
    address_at, control_at = np.flatnonzero(is_address), np.flatnonzero(~is_address)
    address_words = w[address_at]
    control, control_changes = _control(w[control_at], state)
    # control words before each address word (in place: address_at is not needed any more)
    controls_before = np.subtract(address_at, np.arange(address_at.size), out=address_at)
    vectors, vector_changes = _vectors(address_words, state)
    if vectors is not None and vectors.events > _BITS_RATIO * (address_words.size - vectors.n_words):
        columns, n_prefix, no_column = _events_by_bits(controls_before, address_words, vectors, control)
    else:
        columns, n_prefix, no_column = _events_by_repeat(controls_before, address_words, vectors, control)
    columns, dropped = _drop_unknown(columns, n_prefix, no_column)
    new = replace(state, **control_changes, **vector_changes, dropped=state.dropped + dropped)
    return Decoded(*columns), new


@dataclass
class _Control:
    """Time and row in force after the first k control words (the words other than
    ADDR_X..VECT_8), k = 0..len(words); below k = `unknown` the time or the row is unknown."""
    t_us: np.ndarray
    y: np.ndarray
    unknown: int


def _control(words: np.ndarray, state: Evt3State) -> tuple[_Control, Changes]:
    """The forward fills of time and row over the control words: a repeat over the runs between
    TIME_* words (then, if only ADDR_Y words remain, position minus that count is the row's
    index; else a repeat over the runs between ADDR_Y words)."""
    kind = words >> 12
    time_at = np.flatnonzero((kind == TIME_LOW) | (kind == TIME_HIGH))
    row_at = np.flatnonzero(kind == ADDR_Y)
    times, time_changes = _times(words[time_at], state)
    rows, row_changes = _rows(words[row_at], state)
    times_before = np.repeat(np.arange(times.size), np.diff(time_at, prepend=-1, append=words.size))
    t_after = times[times_before]  # times_before[k]: TIME_* words among the first k
    if time_at.size + row_at.size == words.size:  # no ignored words: the others are ADDR_Y
        rows_before = np.arange(times_before.size)
        y_after = np.take(rows, np.subtract(rows_before, times_before, out=rows_before))
    else:
        y_after = np.repeat(rows, np.diff(row_at, prepend=-1, append=words.size))
    unknown = 0
    if state.t_us < 0:
        first_known = int(np.searchsorted(times, 0))  # times never decrease
        unknown = words.size + 1 if first_known == times.size else int(time_at[first_known - 1]) + 1
    if state.y < 0:
        unknown = max(unknown, int(row_at[0]) + 1 if row_at.size else words.size + 1)
    return _Control(t_after, y_after, unknown), {**time_changes, **row_changes}


def _rows(row_words: np.ndarray, state: Evt3State) -> tuple[np.ndarray, Changes]:
    """[row before the block (any value if unknown: those events are dropped), row of each
    ADDR_Y], as uint16 like the output."""
    rows = np.empty(row_words.size + 1, np.uint16)
    rows[0] = max(state.y, 0)
    np.bitwise_and(row_words, 0x7FF, out=rows[1:])
    return rows, ({"y": int(rows[-1])} if row_words.size else {})


@dataclass
class _Vectors:
    """The VECT_12 / VECT_8 words of a block, each with: its index among the address words
    (`at`) and among the ADDR_X / vector words (`event_word_at`), its event count, the x of its
    bit 0, its polarity and mask. The first `n_unknown` have no column (no VECT_BASE_X yet)."""
    at: np.ndarray
    event_word_at: np.ndarray
    base_at: np.ndarray  # index of each VECT_BASE_X among the address words
    count: np.ndarray
    base: np.ndarray  # uint16, wrapped like the output x
    pol: np.ndarray
    mask: np.ndarray
    n_unknown: int
    n_words: int  # VECT_BASE_X and vector words
    events: int


def _vectors(address_words: np.ndarray, state: Evt3State) -> tuple[_Vectors | None, Changes]:
    """The vectors among the address words (None if there are neither vectors nor bases), and
    the carried base and polarity after them."""
    vector_at = np.flatnonzero(address_words >= (VECT_BASE_X << 12))  # bases and vectors
    if vector_at.size == 0:
        return None, {}
    words = address_words[vector_at]
    is_base = words < (VECT_12 << 12)
    base_rank, vector_rank = np.flatnonzero(is_base), np.flatnonzero(~is_base)
    vector_words = words[vector_rank]
    is_12 = vector_words < (VECT_8 << 12)
    base, pol, n_base, changes = _bases(words[base_rank], base_rank, vector_rank, is_12, state)
    mask = vector_words & np.where(is_12, np.uint16(0xFFF), np.uint16(0xFF))
    n_unknown = 0 if state.base_x >= 0 else int(base_rank[0]) if base_rank.size else vector_rank.size
    count = _POPCOUNT[mask]
    at = vector_at[vector_rank]
    # among the ADDR_X / vector words, a vector's index is `at` minus the bases before it
    return _Vectors(at, at - n_base, vector_at[base_rank], count, base, pol, mask, n_unknown,
                    vector_at.size, int(count.sum())), changes


# what both event builders return: [x, y, t_us, p], how many lead events have no time or row,
# and the indices of the events without a column
_Events = tuple[list[np.ndarray], int, np.ndarray]


def _events_by_repeat(controls_before: np.ndarray, address_words: np.ndarray,
                      vectors: _Vectors | None, control: _Control) -> _Events:
    """The events when most are ADDR_X: the word of each event is a repeat of the words by their
    event counts, x and p are read from it, then the vectors' events (few) are overwritten."""
    per_word = (address_words < (VECT_BASE_X << 12)).astype(np.intp)  # ADDR_X: 1, VECT_BASE_X: 0
    if vectors is not None:
        per_word[vectors.at] = vectors.count
    word_of_event = np.repeat(np.arange(address_words.size), per_word)
    controls = np.take(controls_before, word_of_event)
    words = np.take(address_words, word_of_event)
    p = (words >= ((ADDR_X << 12) | 0x800)).view(np.uint8)  # bit 11 of an ADDR_X
    x = np.bitwise_and(words, 0x7FF, out=words)
    columns = [x, np.take(control.y, controls), control.t_us[controls], p]
    n_prefix = int(np.searchsorted(controls, control.unknown))
    if vectors is None:
        return columns, n_prefix, np.zeros(0, np.intp)
    # event j of the vectors (in order) is set bit b of vector v: its index among all events
    # is j plus the ADDR_X words before v, its x is v's base plus b
    v, b = _set_bits(vectors.mask)
    addr_x_before = vectors.event_word_at - np.arange(vectors.event_word_at.size)
    at = np.arange(v.size) + np.take(addr_x_before, v)
    x[at] = np.take(vectors.base, v) + b
    p[at] = np.take(vectors.pol, v)
    return columns, n_prefix, at[:int(vectors.count[:vectors.n_unknown].sum())]


def _set_bits(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(index of the mask, bit position as uint16) of every set bit of the uint16 masks, in
    order: unpacked 16 bits per mask (fast) and located with one flatnonzero."""
    bits = np.unpackbits(mask.astype("<u2", copy=False).view(np.uint8), bitorder="little")
    at = np.flatnonzero(bits.view(bool))
    b = at.astype(np.uint16)
    b &= 15
    return np.right_shift(at, 4, out=at), b


def _events_by_bits(controls_before: np.ndarray, address_words: np.ndarray, vectors: _Vectors,
                    control: _Control) -> _Events:
    """As _events_by_repeat, when most events come from vectors: the set bits of the masks of
    the ADDR_X / vector words (an ADDR_X: bit 0), unpacked 16 per word, give the word and the
    x offset of every event at once, in stream order; word values are gathered by event."""
    is_event_word = np.ones(address_words.size, bool)
    is_event_word[vectors.base_at] = False
    event_word_at = np.flatnonzero(is_event_word)  # the ADDR_X and vector words
    words = address_words[event_word_at]
    mask = (words < (VECT_BASE_X << 12)).astype(np.uint16)  # ADDR_X: one event, at bit 0
    mask[vectors.event_word_at] = vectors.mask
    x0, p0 = words & 0x7FF, (words >= ((ADDR_X << 12) | 0x800)).view(np.uint8)
    x0[vectors.event_word_at], p0[vectors.event_word_at] = vectors.base, vectors.pol
    word, dx = _set_bits(mask)  # each event's word (among the event words) and x offset
    x = np.take(x0, word)
    x += dx
    controls = controls_before[event_word_at]
    columns = [x, np.take(np.take(control.y, controls), word), np.take(control.t_us[controls], word),
               np.take(p0, word)]
    n_prefix = int(np.searchsorted(word, np.searchsorted(controls, control.unknown)))
    no_column = np.zeros(0, np.intp)
    if vectors.n_unknown:  # events of the first vectors, which lie before all others' events
        last = int(vectors.event_word_at[vectors.n_unknown - 1])
        unknown = np.zeros(last + 1, bool)
        unknown[vectors.event_word_at[:vectors.n_unknown]] = True
        no_column = np.flatnonzero(unknown[word[:np.searchsorted(word, last, side="right")]])
    return columns, n_prefix, no_column


def _drop_unknown(columns: list[np.ndarray], n_prefix: int,
                  no_column: np.ndarray) -> tuple[list[np.ndarray], int]:
    """Drops the events whose time, row or column is unknown: the first n_prefix (before the
    first time / row when the block starts without one) and `no_column`, those of the vectors
    before the first VECT_BASE_X; returns the columns and how many were dropped. They all lie in
    a prefix of the events, which is compacted in place; the columns returned are views."""
    size = max(n_prefix, int(no_column[-1]) + 1 if no_column.size else 0)
    if size == 0:
        return columns, 0
    keep = np.ones(size, bool)
    keep[:n_prefix] = False
    keep[no_column] = False
    kept = int(np.count_nonzero(keep))
    out = []
    for c in columns:
        c[size - kept:size] = c[:size][keep]
        out.append(c[size - kept:])
    return out, size - kept


def _count(flags: np.ndarray) -> np.ndarray:
    """Number of flagged words up to and including each word (as indices; fast on a bool view)."""
    return np.cumsum(flags.view(np.int8), dtype=np.intp)


def _times(time_words: np.ndarray, state: Evt3State) -> tuple[np.ndarray, Changes]:
    """[time before the block, running-maximum time after each TIME_HIGH / TIME_LOW word]."""
    is_high = time_words >= (TIME_HIGH << 12)
    raw_high = (time_words[np.flatnonzero(is_high)] & 0xFFF).astype(np.int64)
    changes: Changes = {}
    if raw_high.size:
        prev = np.concatenate([[state.last_high if state.last_high >= 0 else raw_high[0]], raw_high[:-1]])
        wraps = state.wraps + np.cumsum(prev - raw_high > _HALF_HIGH)
        high = np.maximum.accumulate(np.maximum(raw_high + (wraps << 12), state.high))
        changes = {"last_high": int(raw_high[-1]), "wraps": int(wraps[-1]), "high": int(high[-1])}
    else:
        high = np.zeros(0, np.int64)
    proposal = np.concatenate([[state.high], high])[_count(is_high)] << 12
    proposal |= np.where(is_high, 0, time_words & 0xFFF)
    if state.high < 0:  # words before the first TIME_HIGH propose no time
        proposal[:int(np.argmax(is_high)) if raw_high.size else proposal.size] = -1
    if proposal.size:
        proposal[0] = max(proposal[0], state.t_us)
        np.maximum.accumulate(proposal, out=proposal)
    times = np.concatenate([[state.t_us], proposal])
    return times, {**changes, "t_us": int(times[-1])}


def _bases(base_words: np.ndarray, base_rank: np.ndarray, vector_rank: np.ndarray,
           is_12: np.ndarray, state: Evt3State) -> tuple[np.ndarray, np.ndarray, np.ndarray, Changes]:
    """x of each vector's bit 0 (uint16, wrapped like the output x), its polarity and the
    number of VECT_BASE_X words before it, from the bases' words, where the bases and the
    vectors are at base_rank and vector_rank among the base / vector words, and which vectors
    are VECT_12. A vector's base is the last VECT_BASE_X plus the 12 / 8 steps of the vectors
    since. As the words are only bases and vectors, a vector's position minus its rank counts
    the bases before it (and a base's position minus its rank, the vectors before it)."""
    steps = np.zeros(vector_rank.size + 1, np.intp)  # steps of the vectors before each, and in all
    np.cumsum(np.where(is_12, 12, 8), out=steps[1:])
    # origin of base j: its x minus the steps of the vectors before it; [0]: the carried state
    origin = np.empty(base_rank.size + 1, np.intp)
    origin[0] = state.base_x
    np.bitwise_and(base_words, 0x7FF, out=origin[1:])
    origin[1:] -= steps[base_rank - np.arange(base_rank.size)]
    pols = np.empty(base_rank.size + 1, np.uint8)
    pols[0] = max(state.pol, 0)
    pols[1:] = base_words >= ((VECT_BASE_X << 12) | 0x800)  # bit 11
    n_base = vector_rank - np.arange(vector_rank.size)  # bases before each vector
    base = origin[n_base]
    base += steps[:-1]
    changes: Changes = {}
    if base_rank.size or state.base_x >= 0:
        changes["base_x"] = int(origin[-1] + steps[-1])
    if base_rank.size:
        changes["pol"] = int(pols[-1])
    return base.astype(np.uint16), pols[n_base], n_base, changes


EXT_TRIGGER = 0xA


def decode_evt3_triggers(words: np.ndarray, state: Evt3State) -> tuple[np.ndarray, np.ndarray]:
    """(t_us, 12-bit value: edge = bit 0, id = bits 11-8) of the EXT_TRIGGER words, timed by
    the same policy as the CD events. `state` is the state *before* these words (as passed to
    decode_evt3); it is not changed. Triggers before the first TIME_HIGH are dropped."""
    w = np.asarray(words, dtype="<u2")
    typ = w >> 12
    trig = np.flatnonzero(typ == EXT_TRIGGER)
    if trig.size == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.uint16)
    ti = np.flatnonzero((typ == TIME_LOW) | (typ == TIME_HIGH))
    times, _ = _times(w[ti], state)
    t_us = times[np.searchsorted(ti, trig)]  # the time after the TIME_* words before each
    known = t_us >= 0
    return t_us[known], (w[trig] & 0xFFF)[known]


# popcount of every 12-bit mask (events per vector word)
_POPCOUNT = ((np.arange(4096)[:, None] >> np.arange(12)) & 1).sum(1).astype(np.intp)
