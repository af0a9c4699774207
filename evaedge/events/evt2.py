"""Prophesee EVT 2.0: the decoder (native, or vectorised numpy) and an encoder for tests and
benchmarks.

32-bit little-endian words, type = w >> 28 (aestream/faery `src/evt/decoder.rs`):
0x0 CD_OFF / 0x1 CD_ON: ts_lsb = bits 27-22, x = bits 21-11, y = bits 10-0;
0x8 EVT_TIME_HIGH: bits 27-0 = t >> 6; 0xA EXT_TRIGGER (timed, not an event); 0xE/0xF ignored.

Time policy (as faery, whose digests of evt2.raw this decoder reproduces):
- t = (time_high << 6) | ts_lsb, then the running maximum: a word whose time is below the last one
  gets the last one (time never decreases; x, y, p are kept).
- TIME_HIGH wraps at 2^34 µs: a TIME_HIGH more than half its range below the previous one counts
  as a wrap (+2^34 µs); a smaller decrease is a glitch, absorbed by the running maximum.
- CD words before the first TIME_HIGH have no known time and are dropped (counted in `dropped`).
The state carries across blocks, so decoding a file in pieces gives the same events.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from evaedge.events.scan import Decoded, astuple, into, native_columns
from evaedge.native import decoders

_HIGH_BITS = 28
_HALF_HIGH = 1 << (_HIGH_BITS - 1)


@dataclass
class Evt2State:
    last_high: int = -1  # raw 28-bit value of the last TIME_HIGH, -1 before the first
    wraps: int = 0  # 2^34 µs roll-overs so far
    t_us: int = -1  # running maximum of the time
    dropped: int = 0  # CD words before the first TIME_HIGH

    def copy(self) -> "Evt2State":
        return Evt2State(self.last_high, self.wraps, self.t_us, self.dropped)

    @property
    def last_high_abs(self) -> int:
        """The last TIME_HIGH with its roll-overs, -1 before the first."""
        return self.last_high + (self.wraps << _HIGH_BITS) if self.last_high >= 0 else -1


def decode_evt2(words: np.ndarray, state: Evt2State,
                out: Decoded | None = None) -> tuple[Decoded, Evt2State]:
    """Decode uint32 words; returns the CD events and the state after the last word. With `out`
    (room for one event per word) the events are written into its head. The native decoder when
    the library is there, else decode_evt2_numpy (the same events)."""
    if decoders.available():
        columns, values = decoders.decode_evt2(words, astuple(state), native_columns(out))
        return Decoded(*columns), Evt2State(*values)
    dec, new = decode_evt2_numpy(words, state)
    return into(out, dec), new


def decode_evt2_numpy(words: np.ndarray, state: Evt2State) -> tuple[Decoded, Evt2State]:
    """decode_evt2 in numpy (the fallback without the native library)."""
    w = np.asarray(words, dtype="<u4")
    typ = w >> 28
    is_th = typ == 8
    th = np.flatnonzero(is_th)
    high, new = _unwrapped_highs(w[th], state)
    has_trigger = bool((typ == 10).any())
    timed = (typ <= 1) | (typ == 10) if has_trigger else typ <= 1
    ti = np.flatnonzero(timed)
    wt = w[ti]
    # TIME_HIGH words before each timed word: without other word types, position - rank
    if ti.size + th.size == w.size:
        n_th = ti - np.arange(ti.size)
    else:
        n_th = np.cumsum(is_th.view(np.int8), dtype=np.intp)[ti]
    t = np.concatenate([[state.last_high_abs], high])[n_th] << 6
    t |= (wt >> 22) & 0x3F
    if state.last_high < 0:  # words before the first TIME_HIGH have no time
        unknown = int(np.searchsorted(n_th, 1))
        t[:unknown] = -1
    if t.size:
        t[0] = max(int(t[0]), state.t_us)
        np.maximum.accumulate(t, out=t)
        new.t_us = int(t[-1])
    keep = slice(None)
    if has_trigger or (state.last_high < 0 and t.size and t[0] < 0):
        keep = (typ[ti] <= 1) & (t >= 0)
        new.dropped += int(np.count_nonzero((typ[ti] <= 1) & (t < 0)))
        wt, t = wt[keep], t[keep]
    dec = Decoded(((wt >> 11) & 0x7FF).astype(np.uint16), (wt & 0x7FF).astype(np.uint16), t,
                  (wt >> 28).astype(np.uint8))
    return dec, new


def _unwrapped_highs(raw: np.ndarray, state: Evt2State) -> tuple[np.ndarray, Evt2State]:
    """Absolute time_high values (units of 64 µs) with 2^34 µs roll-overs added."""
    new = state.copy()
    if raw.size == 0:
        return np.zeros(0, np.int64), new
    h = (raw & 0xFFFFFFF).astype(np.int64)
    prev = np.empty_like(h)
    prev[0] = state.last_high if state.last_high >= 0 else h[0]
    prev[1:] = h[:-1]
    wraps = state.wraps + np.cumsum(prev - h > _HALF_HIGH)
    new.last_high, new.wraps = int(h[-1]), int(wraps[-1])
    return h + (wraps << _HIGH_BITS), new


def encode_evt2(t_us: np.ndarray, x: np.ndarray, y: np.ndarray, p: np.ndarray,
                keepalive_every: int = 0) -> np.ndarray:
    """Events (t non-decreasing) -> EVT 2.0 words: a TIME_HIGH whenever t >> 6 changes (and, with
    keepalive_every=k, repeated after every k events), then one CD word per event. Times are
    written modulo 2^34, as a sensor does."""
    t_us = np.asarray(t_us, np.int64)
    n = t_us.size
    high = (t_us >> 6) & 0xFFFFFFF
    need = np.ones(n, bool)
    need[1:] = (t_us[1:] >> 6) != (t_us[:-1] >> 6)
    if keepalive_every:
        need[::keepalive_every] = True
    cd = ((np.asarray(p, np.uint32) & 1) << 28) | (((t_us & 0x3F).astype(np.uint32)) << 22) \
        | ((np.asarray(x, np.uint32) & 0x7FF) << 11) | (np.asarray(y, np.uint32) & 0x7FF)
    th = (np.uint32(8) << 28) | high.astype(np.uint32)
    pos = np.arange(n) + np.cumsum(need)  # position of each CD word
    out = np.empty(n + int(need.sum()), np.uint32)
    out[pos] = cd
    out[pos[need] - 1] = th[need]
    return out.astype("<u4")
