"""Prophesee EVT 3.0: vectorised decoder (and an encoder for tests and benchmarks).

16-bit little-endian words, type = w >> 12 (FORMATS.md §3.6; aestream/faery, expelliarmus,
event_camera_codecs): 0x0 ADDR_Y (y = bits 10-0), 0x2 ADDR_X (x = bits 10-0, p = bit 11, one event),
0x3 VECT_BASE_X (base x, p = bit 11), 0x4 VECT_12 / 0x5 VECT_8 (mask of events at base+0.., then
base += 12 / 8), 0x6 TIME_LOW (t bits 11-0), 0x8 TIME_HIGH (t bits 23-12), others ignored.

The decoder is stateful but has no per-event Python loop: every "current value" (y, time, base x,
polarity) is a forward fill, i.e. an index into the words that set it, taken from a cumulative sum
of "this word sets it" flags (or, where only two kinds of word remain, position minus rank);
vector bases are the last VECT_BASE_X plus a cumulative sum of the 12 / 8 steps since; vector
masks are expanded through tables of popcounts and set-bit positions.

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
ADDR_Y, ADDR_X, VECT_BASE_X, VECT_12, VECT_8, TIME_LOW, TIME_HIGH = 0x0, 0x2, 0x3, 0x4, 0x5, 0x6, 0x8
_STEP = np.zeros(16, np.int32)
_STEP[VECT_12], _STEP[VECT_8] = 12, 8
_MASK = np.zeros(16, np.uint16)
_MASK[ADDR_X], _MASK[VECT_12], _MASK[VECT_8] = 0, 0xFFF, 0xFF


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
    typ = w >> 12
    new = state.copy()
    is_time = (typ == TIME_LOW) | (typ == TIME_HIGH)
    tw = np.flatnonzero(is_time)
    times = _times(w[tw], state, new)
    yw = np.flatnonzero(typ == ADDR_Y)
    ys = np.concatenate([[state.y], (w[yw] & 0x7FF).astype(np.int32)])
    new.y = int(ys[-1])
    rel = np.flatnonzero((typ - 2) <= VECT_8 - 2)  # ADDR_X, VECT_BASE_X, VECT_12, VECT_8
    r_ev, x0, pol, vec, mask_v = _columns(w[rel], state, new)
    ev = rel[r_ev]
    # forward fills: the time / row in force at an event word = how many such words precede it
    n_time = np.cumsum(is_time.view(np.int8), dtype=np.intp)[ev]
    if tw.size + yw.size + rel.size == w.size:  # no other word types: the rest are ADDR_Y
        n_y = ev - r_ev - n_time
    else:
        n_y = np.cumsum((typ == ADDR_Y).view(np.int8), dtype=np.intp)[ev]
    t_w, y_w = times[n_time], ys[n_y]
    ok = _known(t_w, y_w, x0, state)
    if vec is not None:
        spread = _expand(x0, vec, mask_v)
        if spread is not None:
            t_w, y_w, pol, x0 = (spread(a) for a in (t_w, y_w, pol, x0))
            x0[spread.extra_pos] += spread.extra_dx
            ok = None if ok is None else spread(ok)
    if ok is not None:
        new.dropped += int(np.count_nonzero(~ok))
        t_w, y_w, x0, pol = t_w[ok], y_w[ok], x0[ok], pol[ok]
    return Decoded(x0.astype(np.uint16), y_w.astype(np.uint16), t_w, pol.astype(np.uint8)), new


def _known(t_w, y_w, x0, state) -> np.ndarray | None:
    """Event words whose time, row and column are known (None: all are, the usual case once
    the first block has set every state variable)."""
    ok = None
    for values, was_set in ((t_w, state.t_us >= 0), (y_w, state.y >= 0), (x0, state.base_x >= 0)):
        if not was_set:
            ok = values >= 0 if ok is None else ok & (values >= 0)
    return None if ok is None or ok.all() else ok


def _columns(wr, state, new):
    """From the ADDR_X / VECT_BASE_X / VECT_12 / VECT_8 words: which are event words (index into
    wr), the x of their first possible event and polarity; and for the vector words among them
    (None if there is none) their index among the event words and their bit masks."""
    vb = np.flatnonzero(wr >= (VECT_BASE_X << 12))
    if vb.size == 0:  # only ADDR_X words: one event each, no vector state
        return np.arange(wr.size), (wr & 0x7FF).astype(np.int32), (wr >> 11) & 1, None, None
    base_v, pol_v = _bases(wr[vb], state, new)
    r_ev = np.flatnonzero((wr >> 12) != VECT_BASE_X)  # VECT_BASE_X words make no event
    we = wr[r_ev]
    vec = np.flatnonzero(we >= (VECT_12 << 12))  # the vector words among the event words
    x0 = (we & 0x7FF).astype(np.int32)
    pol = (we >> 11) & 1
    x0[vec], pol[vec] = base_v, pol_v
    wv = we[vec]
    return r_ev, x0, pol, vec, wv & _MASK[wv >> 12]


def _count(flags: np.ndarray) -> np.ndarray:
    """Number of flagged words up to and including each word (as indices; fast on a bool view)."""
    return np.cumsum(flags.view(np.int8), dtype=np.intp)


class _Spread:
    """Places per-word values at their events: a word's first event at `first[word]`, the 2nd,
    3rd, ... events of vector words at `extra_pos` (copies of word `extra_src`, x moved by
    `extra_dx`). Scatters instead of np.repeat, which is slow for many small counts."""

    def __init__(self, first, total, words, extra_src, extra_pos, extra_dx):
        self.first, self.total, self.words = first, total, words
        self.extra_src, self.extra_pos, self.extra_dx = extra_src, extra_pos, extra_dx

    def __call__(self, values: np.ndarray) -> np.ndarray:
        out = np.empty(self.total, values.dtype)
        out[self.first] = values if self.words is None else values[self.words]
        out[self.extra_pos] = values[self.extra_src]
        return out


class _Gather:
    """Every event gathers its word's values (`rows`); x moved by `extra_dx` (every event)."""

    def __init__(self, rows, dx):
        self.rows, self.extra_pos, self.extra_dx = rows, slice(None), dx

    def __call__(self, values: np.ndarray) -> np.ndarray:
        return values[self.rows]


def _gather_rows(vec, mask_v, n_ev, first, total):
    """(source word of each event, x offset of each event from its word's x0). The source word
    is a cumulative count of "first event of a word" flags (np.repeat is slow for many small
    counts); the offsets come from a table of set-bit positions."""
    starts = np.zeros(total + 1, bool)
    starts[first] = True  # a word without events (empty mask) shares the next word's start
    if n_ev.all():
        rows = np.cumsum(starts[:total].view(np.int8), dtype=np.intp) - 1
    else:  # map each event to the last word starting at or before it
        nz = np.flatnonzero(n_ev)
        rows = nz[np.searchsorted(first[nz], np.arange(total), side="right") - 1]
    mask = np.ones(n_ev.size, np.intp)  # ADDR_X: one event at bit 0
    mask[vec] = mask_v
    rank = np.arange(total) - first[rows]  # rank of each event within its word
    return rows, _BIT_POS[mask[rows] * 12 + rank]


def _expand(x0: np.ndarray, vec: np.ndarray, mask_v: np.ndarray) -> _Spread | None:
    """Vector words make one event per set bit, in bit order. Moves x0 of each vector word to its
    first set bit (in place); returns how to spread word values over events (None: one event per
    word), with the x offsets of the 2nd, 3rd, ... events from a table of set-bit positions."""
    n_v = _POPCOUNT[mask_v]
    if (n_v == 1).all():
        x0[vec] += _BIT_POS[mask_v * 12]
        return None
    n_ev = np.ones(x0.size, np.intp)
    n_ev[vec] = n_v
    first = np.cumsum(n_ev) - n_ev  # index of each word's first event
    total = int(first[-1] + n_ev[-1])
    if total > 2 * x0.size:  # mostly multi-event vectors: gather by source word is cheaper
        return _Gather(*_gather_rows(vec, mask_v, n_ev, first, total))
    x0[vec] += _BIT_POS[mask_v * 12]
    multi = n_v > 1
    src = vec[multi]
    more = n_v[multi] - 1  # events after the first
    extra_src = np.repeat(src, more)
    k = 1 + np.arange(extra_src.size) - np.repeat(np.cumsum(more) - more, more)
    m12 = np.repeat(mask_v[multi], more) * 12
    dx = _BIT_POS[m12 + k] - _BIT_POS[m12]
    words = None if (n_v > 0).all() else np.flatnonzero(n_ev)  # empty vectors make none
    return _Spread(first if words is None else first[words], total, words, extra_src,
                   first[extra_src] + k, dx)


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


def _bases(wv, state, new):
    """For the VECT_BASE_X / VECT_12 / VECT_8 words: x of each vector's bit 0 and its polarity.
    A vector's base is the last VECT_BASE_X plus the 12 / 8 steps of the vectors since. As the
    words are only bases and vectors, a vector's position minus its rank counts the bases
    before it (and a base's position minus its rank, the vectors before it)."""
    tv = wv >> 12
    bi = np.flatnonzero(tv == VECT_BASE_X)
    vi = np.flatnonzero(tv != VECT_BASE_X)
    steps = np.concatenate([[0], np.cumsum(np.where(tv[vi] == VECT_12, 12, 8))])
    wb = wv[bi]
    # origin of base j: its x minus the steps of the vectors before it; [0]: the carried state
    origin = np.concatenate([[state.base_x], (wb & 0x7FF).astype(np.intp)
                             - steps[bi - np.arange(bi.size)]])
    pols = np.concatenate([[state.pol], (wb >> 11) & 1])
    n_base = vi - np.arange(vi.size)  # bases before each vector
    base = origin[n_base] + steps[:-1]
    if state.base_x < 0:  # vectors before the first VECT_BASE_X have no column
        base[n_base == 0] = -1
    if bi.size or state.base_x >= 0:
        new.base_x = int(origin[-1] + steps[-1])
    new.pol = int(pols[-1])
    return base, pols[n_base]


def _bit_tables() -> tuple[np.ndarray, np.ndarray]:
    """Popcount of every 12-bit mask, and _BIT_POS[12 m + k] = position of the k-th set bit of m."""
    bits = (np.arange(4096)[:, None] >> np.arange(12)) & 1
    order = np.argsort(1 - bits, axis=1, kind="stable")  # set bits first, in bit order
    return bits.sum(1).astype(np.int32), order.astype(np.int32).ravel()


_POPCOUNT, _BIT_POS = _bit_tables()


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
