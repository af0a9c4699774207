"""Prophesee EVT 3.0: vectorised decoder (and an encoder for tests and benchmarks).

16-bit little-endian words, type = w >> 12 (FORMATS.md §3.6; aestream/faery, expelliarmus,
event_camera_codecs): 0x0 ADDR_Y (y = bits 10-0), 0x2 ADDR_X (x = bits 10-0, p = bit 11, one event),
0x3 VECT_BASE_X (base x, p = bit 11), 0x4 VECT_12 / 0x5 VECT_8 (mask of events at base+0.., then
base += 12 / 8), 0x6 TIME_LOW (t bits 11-0), 0x8 TIME_HIGH (t bits 23-12), others ignored.

The decoder is stateful but has no per-event Python loop, and makes few passes over the words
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

Time policy (the EVT 3.0 timestamp trap, FORMATS.md §3.6), as faery: time never decreases and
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

from .scan import Decoded

_HALF_HIGH = 1 << 11
# unpack vector bits for all events once the vectors' events outnumber ADDR_X words this much
# (the measured crossover, real events mixed with synthetic edges: 1.1-1.5)
_BITS_RATIO = 1.25
ADDR_Y, ADDR_X, VECT_BASE_X, VECT_12, VECT_8, TIME_LOW, TIME_HIGH = 0x0, 0x2, 0x3, 0x4, 0x5, 0x6, 0x8


@dataclass
class Evt3State:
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


def decode_evt3(words: np.ndarray, state: Evt3State) -> tuple[Decoded, Evt3State]:
    """Decode uint16 words; returns the CD events and the state after the last word."""
    w = np.asarray(words, dtype="<u2")
    new = state.copy()
    # ADDR_X, VECT_BASE_X, VECT_12, VECT_8 (uint16: smaller types wrap round) vs the others
    is_ev = (w - (ADDR_X << 12)) < ((VECT_8 + 1 - ADDR_X) << 12)
    ew, cw = np.flatnonzero(is_ev), np.flatnonzero(~is_ev)
    we = w[ew]
    ctl = _control(w[cw], state, new)
    # control words before each ADDR_X..VECT_8 word (in place: ew is not needed any more)
    k_e = np.subtract(ew, np.arange(ew.size), out=ew)
    vec = _vectors(we, state, new)
    if vec is not None and vec.events > _BITS_RATIO * (we.size - vec.n_words):
        cols, n_prefix, no_col = _events_by_bits(k_e, we, vec, ctl)
    else:
        cols, n_prefix, no_col = _events_by_repeat(k_e, we, vec, ctl)
    return Decoded(*_drop_unknown(cols, n_prefix, no_col, new)), new


@dataclass
class _Control:
    """Time and row in force after the first k control words (the words other than
    ADDR_X..VECT_8), k = 0..len(words); below k = `unknown` the time or the row is unknown."""
    t_us: np.ndarray
    y: np.ndarray
    unknown: int


def _control(wc: np.ndarray, state: Evt3State, new: Evt3State) -> _Control:
    """The forward fills of time and row over the control words: a repeat over the runs between
    TIME_* words (then, if only ADDR_Y words remain, position minus that count is the row's
    index; else a repeat over the runs between ADDR_Y words)."""
    typ = wc >> 12
    ti = np.flatnonzero((typ == TIME_LOW) | (typ == TIME_HIGH))
    yi = np.flatnonzero(typ == ADDR_Y)
    times = _times(wc[ti], state, new)
    ys = _rows(wc[yi], state, new)
    n_t = np.repeat(np.arange(times.size), np.diff(ti, prepend=-1, append=wc.size))
    t_after = times[n_t]  # n_t: TIME_* words among the first k
    if ti.size + yi.size == wc.size:  # no ignored words: the others among the first k are ADDR_Y
        n_y = np.arange(n_t.size)
        y_after = np.take(ys, np.subtract(n_y, n_t, out=n_y))
    else:
        y_after = np.repeat(ys, np.diff(yi, prepend=-1, append=wc.size))
    unknown = 0
    if state.t_us < 0:
        i0 = int(np.searchsorted(times, 0))  # first known time (times never decrease)
        unknown = wc.size + 1 if i0 == times.size else int(ti[i0 - 1]) + 1
    if state.y < 0:
        unknown = max(unknown, int(yi[0]) + 1 if yi.size else wc.size + 1)
    return _Control(t_after, y_after, unknown)


def _rows(wy: np.ndarray, state: Evt3State, new: Evt3State) -> np.ndarray:
    """[row before the block (any value if unknown: those events are dropped), row of each
    ADDR_Y], as uint16 like the output."""
    ys = np.empty(wy.size + 1, np.uint16)
    ys[0] = max(state.y, 0)
    np.bitwise_and(wy, 0x7FF, out=ys[1:])
    if wy.size:
        new.y = int(ys[-1])
    return ys


@dataclass
class _Vectors:
    """The VECT_12 / VECT_8 words of a block, each with: its index among the ADDR_X..VECT_8
    words (`at`) and among the ADDR_X / vector words (`ev_at`), its event count, the x of its
    bit 0, its polarity and mask. The first `n_unknown` have no column (no VECT_BASE_X yet)."""
    at: np.ndarray
    ev_at: np.ndarray
    base_at: np.ndarray  # index of each VECT_BASE_X among the ADDR_X..VECT_8 words
    count: np.ndarray
    base: np.ndarray  # uint16, wrapped like the output x
    pol: np.ndarray
    mask: np.ndarray
    n_unknown: int
    n_words: int  # VECT_BASE_X and vector words
    events: int


def _vectors(we: np.ndarray, state: Evt3State, new: Evt3State) -> _Vectors | None:
    """The vectors among the ADDR_X / VECT_BASE_X / VECT_12 / VECT_8 words (None if there are
    neither vectors nor bases; updates the carried base and polarity)."""
    bv = np.flatnonzero(we >= (VECT_BASE_X << 12))
    if bv.size == 0:
        return None
    wv = we[bv]
    is_base = wv < (VECT_12 << 12)
    bi, vi = np.flatnonzero(is_base), np.flatnonzero(~is_base)
    wvec = wv[vi]
    is_12 = wvec < (VECT_8 << 12)
    base, pol, n_base = _bases(wv[bi], bi, vi, is_12, state, new)
    mask = wvec & np.where(is_12, np.uint16(0xFFF), np.uint16(0xFF))
    n_unknown = 0 if state.base_x >= 0 else int(bi[0]) if bi.size else vi.size
    count = _POPCOUNT[mask]
    at = bv[vi]
    # among the ADDR_X / vector words, a vector's index is `at` minus the bases before it
    return _Vectors(at, at - n_base, bv[bi], count, base, pol, mask, n_unknown, bv.size,
                    int(count.sum()))


def _events_by_repeat(k_e, we, vec, ctl):
    """([x, y, t_us, p] of the events, how many lead events have no time or row, indices of the
    events without a column) when most events are ADDR_X: the word of each event is a repeat of
    the words by their event counts, x and p are read from it, then the vectors' events (few)
    are overwritten."""
    per_word = (we < (VECT_BASE_X << 12)).astype(np.intp)  # ADDR_X: one event, VECT_BASE_X: none
    if vec is not None:
        per_word[vec.at] = vec.count
    rows = np.repeat(np.arange(we.size), per_word)  # the word of each event
    k, ws = np.take(k_e, rows), np.take(we, rows)
    p = (ws >= ((ADDR_X << 12) | 0x800)).view(np.uint8)  # bit 11 of an ADDR_X
    x = np.bitwise_and(ws, 0x7FF, out=ws)
    cols = [x, np.take(ctl.y, k), ctl.t_us[k], p]
    n_prefix = int(np.searchsorted(k, ctl.unknown))
    if vec is None:
        return cols, n_prefix, np.zeros(0, np.intp)
    # event j of the vectors (in order) is set bit b of vector v: its index among all events
    # is j plus the ADDR_X words before v, its x is v's base plus b
    v, b = _set_bits(vec.mask)
    pos = np.arange(v.size) + np.take(vec.ev_at - np.arange(vec.ev_at.size), v)
    x[pos] = np.take(vec.base, v) + b
    p[pos] = np.take(vec.pol, v)
    return cols, n_prefix, pos[:int(vec.count[:vec.n_unknown].sum())]


def _set_bits(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(index of the mask, bit position as uint16) of every set bit of the uint16 masks, in
    order: unpacked 16 bits per mask (fast) and located with one flatnonzero."""
    bits = np.unpackbits(mask.astype("<u2", copy=False).view(np.uint8), bitorder="little")
    at = np.flatnonzero(bits.view(bool))
    b = at.astype(np.uint16)
    b &= 15
    return np.right_shift(at, 4, out=at), b


def _events_by_bits(k_e, we, vec, ctl):
    """As _events_by_repeat, when most events come from vectors: the set bits of the masks of
    the ADDR_X / vector words (an ADDR_X: bit 0), unpacked 16 per word, give the word and the
    x offset of every event at once, in stream order; word values are gathered by event."""
    is_ev = np.ones(we.size, bool)
    is_ev[vec.base_at] = False
    ev = np.flatnonzero(is_ev)  # the ADDR_X and vector words
    e = we[ev]
    mask = (e < (VECT_BASE_X << 12)).astype(np.uint16)  # ADDR_X: one event, at bit 0
    mask[vec.ev_at] = vec.mask
    x0, p0 = e & 0x7FF, (e >= ((ADDR_X << 12) | 0x800)).view(np.uint8)
    x0[vec.ev_at], p0[vec.ev_at] = vec.base, vec.pol
    row, dx = _set_bits(mask)  # the event's word among `ev`, its x offset
    x = np.take(x0, row)
    x += dx
    k = k_e[ev]
    cols = [x, np.take(np.take(ctl.y, k), row), np.take(ctl.t_us[k], row), np.take(p0, row)]
    n_prefix = int(np.searchsorted(row, np.searchsorted(k, ctl.unknown)))
    no_col = np.zeros(0, np.intp)
    if vec.n_unknown:  # events of the first vectors, which lie before all others' events
        last = int(vec.ev_at[vec.n_unknown - 1])
        unknown = np.zeros(last + 1, bool)
        unknown[vec.ev_at[:vec.n_unknown]] = True
        no_col = np.flatnonzero(unknown[row[:np.searchsorted(row, last, side="right")]])
    return cols, n_prefix, no_col


def _drop_unknown(cols, n_prefix, no_col, new):
    """Drops (and counts) the events whose time, row or column is unknown: the first n_prefix
    (before the first time / row when the block starts without one) and `no_col`, those of the
    vectors before the first VECT_BASE_X. They all lie in a prefix of the events, which is
    compacted in place; the columns returned are views of the rest."""
    size = max(n_prefix, int(no_col[-1]) + 1 if no_col.size else 0)
    if size == 0:
        return cols
    keep = np.ones(size, bool)
    keep[:n_prefix] = False
    keep[no_col] = False
    kept = int(np.count_nonzero(keep))
    new.dropped += size - kept
    out = []
    for c in cols:
        c[size - kept:size] = c[:size][keep]
        out.append(c[size - kept:])
    return out


def _count(flags: np.ndarray) -> np.ndarray:
    """Number of flagged words up to and including each word (as indices; fast on a bool view)."""
    return np.cumsum(flags.view(np.int8), dtype=np.intp)


def _times(wt: np.ndarray, state: Evt3State, new: Evt3State) -> np.ndarray:
    """[time before the block, running-maximum time after each TIME_HIGH / TIME_LOW word]."""
    is_th = wt >= (TIME_HIGH << 12)
    h = (wt[np.flatnonzero(is_th)] & 0xFFF).astype(np.int64)
    if h.size:
        prev = np.concatenate([[state.last_high if state.last_high >= 0 else h[0]], h[:-1]])
        wraps = state.wraps + np.cumsum(prev - h > _HALF_HIGH)
        high = np.maximum.accumulate(np.maximum(h + (wraps << 12), state.high))
        new.last_high, new.wraps, new.high = int(h[-1]), int(wraps[-1]), int(high[-1])
    else:
        high = np.zeros(0, np.int64)
    prop = np.concatenate([[state.high], high])[_count(is_th)] << 12
    prop |= np.where(is_th, 0, wt & 0xFFF)
    if state.high < 0:  # words before the first TIME_HIGH propose no time
        prop[:int(np.argmax(is_th)) if h.size else prop.size] = -1
    if prop.size:
        prop[0] = max(prop[0], state.t_us)
        np.maximum.accumulate(prop, out=prop)
    times = np.concatenate([[state.t_us], prop])
    new.t_us = int(times[-1])
    return times


def _bases(wb, bi, vi, is_12, state, new):
    """x of each vector's bit 0 (uint16, wrapped like the output x), its polarity and the
    number of VECT_BASE_X words before it, from the bases' words `wb`, where the bases and the
    vectors are among the base / vector words (bi, vi) and which vectors are VECT_12. A
    vector's base is the last VECT_BASE_X plus the 12 / 8 steps of the vectors since. As the
    words are only bases and vectors, a vector's position minus its rank counts the bases
    before it (and a base's position minus its rank, the vectors before it)."""
    steps = np.zeros(vi.size + 1, np.intp)  # steps of the vectors before each, and in all
    np.cumsum(np.where(is_12, 12, 8), out=steps[1:])
    # origin of base j: its x minus the steps of the vectors before it; [0]: the carried state
    origin = np.empty(bi.size + 1, np.intp)
    origin[0] = state.base_x
    np.bitwise_and(wb, 0x7FF, out=origin[1:])
    origin[1:] -= steps[bi - np.arange(bi.size)]
    pols = np.empty(bi.size + 1, np.uint8)
    pols[0] = max(state.pol, 0)
    pols[1:] = wb >= ((VECT_BASE_X << 12) | 0x800)  # bit 11
    n_base = vi - np.arange(vi.size)  # bases before each vector
    base = origin[n_base]
    base += steps[:-1]
    if bi.size or state.base_x >= 0:
        new.base_x = int(origin[-1] + steps[-1])
    if bi.size:
        new.pol = int(pols[-1])
    return base.astype(np.uint16), pols[n_base], n_base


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
    times = _times(w[ti], state, state.copy())
    t_us = times[np.searchsorted(ti, trig)]  # the time after the TIME_* words before each
    known = t_us >= 0
    return t_us[known], (w[trig] & 0xFFF)[known]


# popcount of every 12-bit mask (events per vector word)
_POPCOUNT = ((np.arange(4096)[:, None] >> np.arange(12)) & 1).sum(1).astype(np.intp)


def encode_evt3(t_us: np.ndarray, x: np.ndarray, y: np.ndarray, p: np.ndarray,
                vectors: bool = True) -> np.ndarray:
    """Events -> EVT 3.0 words, as a sensor would write them: TIME_HIGH when t >> 12 changes,
    TIME_LOW when t changes, ADDR_Y when y changes, then ADDR_X, or (vectors=True) VECT_BASE_X +
    VECT_12 / VECT_8 for two or more events with the same t, y, p in one 12-pixel group.
    Times are written modulo 2^24 µs. Decoding returns the events sorted by (t, y, p, x) within
    runs of equal (t, y) — pass events in that order to compare one to one."""
    t_us, x, y, p = (np.asarray(a).astype(np.int64) for a in (t_us, x, y, p))
    n = t_us.size
    grp = _groups(t_us, x, y, p, vectors)
    first = np.flatnonzero(grp.start)
    gt, gy, gp, gx = t_us[first], y[first], p[first], x[first]
    mask = np.bitwise_or.reduceat(1 << (x - 12 * (x // 12)), first) if n else np.zeros(0, np.int64)
    size = np.diff(np.append(first, n))
    new_t = np.ones(first.size, bool)
    new_t[1:] = gt[1:] != gt[:-1]
    new_h = np.ones(first.size, bool)
    new_h[1:] = (gt[1:] >> 12) != (gt[:-1] >> 12)
    new_y = np.ones(first.size, bool)
    new_y[1:] = gy[1:] != gy[:-1]
    vec = size > 1
    nwords = new_h.astype(np.int64) + new_t + new_y + vec + 1
    end = np.cumsum(nwords)
    out = np.zeros(int(end[-1]) if n else 0, np.uint16)
    pos = end - nwords
    for flag, word in ((new_h, (TIME_HIGH << 12) | ((gt >> 12) & 0xFFF)),
                       (new_t, (TIME_LOW << 12) | (gt & 0xFFF)),
                       (new_y, (ADDR_Y << 12) | (gy & 0x7FF))):
        out[pos[flag]] = word[flag]
        pos = pos + flag.astype(np.int64)
    base = 12 * (gx // 12)
    out[pos[vec]] = ((VECT_BASE_X << 12) | (gp << 11) | base)[vec]
    pos = pos + vec.astype(np.int64)
    small = mask < 256
    vword = np.where(small, (VECT_8 << 12) | mask, (VECT_12 << 12) | mask)
    out[pos] = np.where(vec, vword, (ADDR_X << 12) | (gp << 11) | gx)
    return out.astype("<u2")


@dataclass
class _Groups:
    start: np.ndarray  # True where a new word group (one ADDR_X or one vector) starts


def _groups(t, x, y, p, vectors):
    n = t.size
    start = np.ones(n, bool)
    if vectors and n > 1:
        same = (t[1:] == t[:-1]) & (y[1:] == y[:-1]) & (p[1:] == p[:-1]) \
            & (x[1:] // 12 == x[:-1] // 12) & (x[1:] > x[:-1])
        start[1:] = ~same
    return _Groups(start)
