"""Prophesee EVT 3.0 encoder, for tests, benchmarks and synthetic RAW files (`raw.write_raw`).

Kept apart from the decoder (evt3.py) so that the reader reads as one thing; the word layout is
described there.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from evaedge.events.evt3 import ADDR_X, ADDR_Y, TIME_HIGH, TIME_LOW, VECT_8, VECT_12, VECT_BASE_X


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
