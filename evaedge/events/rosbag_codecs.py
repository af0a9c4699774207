"""Decoders of the `event_camera_msgs/msg/EventPacket` payload encodings (numpy, no per-event loop).

Each codec is stateful across messages (the stream is split arbitrarily between packets) and
turns one message's bytes into events in absolute µs. Time follows event_camera_codecs
(`include/event_camera_codecs/*_decoder.h`):
- `evt3`: sensor time (µs since the camera started; `time_base` is 0 and unused), decoded by
  evaedge's EVT 3.0 decoder (evt3.py) with its state carried across messages. External-trigger
  words (type 0xA) are decoded on the side (`TriggerEvents`), not mixed into the CD events.
- `libcaer`: 8-byte libcaer polarity events {uint32 data; int32 ts_us}; x = data >> 17,
  y = (data >> 2) & 0x7FFF, p = (data >> 1) & 1; t = time_base (host ns) / 1000 + ts_us, plus
  2^31 µs each time ts_us rolls over (decreases) inside the packet.
- `libcaer_cmp`: 16-bit words, code = w >> 12: 0 TIME_HIGH (bits 23-12), 1 TIME_LOW (bits 11-0),
  2 ADDR_X (x), 3 ADDR_Y (y, polarity bit 11: one event at the current x), 4 VECT_BASE_Y (base y,
  polarity), 5 VECT_8 (8-bit mask of events at y = base.., then base += 8). The time restarts at 0
  in each packet: t = time_base / 1000 + (high | low); x, base y and polarity carry over.
Events outside the message's width × height are dropped and counted (as event_camera_codecs
does). Time never decreases: a packet that starts before the previous one ended is clamped to
the running maximum (counted in `clamped`), which keeps the reader's promise of sorted time.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from evaedge.events.evt3 import Evt3State, decode_evt3, decode_evt3_triggers
from evaedge.events.scan import Decoded

LIBCAER_ROLLOVER_US = 1 << 31
_CMP_TIME_HIGH, _CMP_TIME_LOW, _CMP_ADDR_X, _CMP_ADDR_Y, _CMP_VECT_BASE_Y, _CMP_VECT_8 = range(6)


@dataclass
class TriggerEvents:
    """External-trigger edges: t_us, edge (0 rising, 1 falling, as event_camera_codecs), id."""
    t_us: np.ndarray
    edge: np.ndarray
    id: np.ndarray

    @classmethod
    def empty(cls) -> "TriggerEvents":
        return cls(np.zeros(0, np.int64), np.zeros(0, np.uint8), np.zeros(0, np.uint8))


@dataclass
class CodecState:
    """What carries from one message to the next (copied, never mutated in place)."""
    evt3: Evt3State = field(default_factory=Evt3State)
    cmp_x: int = 0
    cmp_base_y: int = 0
    cmp_pol: int = 0
    t_last_us: int = -1  # the running maximum of the time so far
    clamped: int = 0  # events moved forward to keep time sorted
    outside: int = 0  # events outside the sensor, dropped

    def copy(self) -> "CodecState":
        return replace(self, evt3=self.evt3.copy())


SUPPORTED_ENCODINGS = ("evt3", "libcaer", "libcaer_cmp")


def decode_packet(encoding: str, payload: np.ndarray, time_base_ns: int, width: int, height: int,
                  state: CodecState, triggers: bool = True) -> tuple[Decoded, TriggerEvents, CodecState]:
    """One message's events (bytes as uint8) -> (CD events, trigger events, state after).
    triggers=False: leave the trigger edges undecoded (empty), for reads of CD events only."""
    new = state.copy()
    edges = TriggerEvents.empty()
    if encoding == "evt3":
        words = _words(payload, 2, "<u2")
        if triggers:
            edges = _evt3_triggers(words, state.evt3)
        dec, new.evt3 = decode_evt3(words, state.evt3)
    elif encoding == "libcaer":
        dec = _decode_libcaer(_words(payload, 8, "<u4"), time_base_ns)
    elif encoding == "libcaer_cmp":
        dec = _decode_libcaer_cmp(_words(payload, 2, "<u2"), time_base_ns, new)
    else:
        raise ValueError(f"unsupported encoding {encoding!r}")
    dec = _inside(dec, width, height, new)
    _clamp_time(dec, new)
    return dec, edges, new


def _words(payload: np.ndarray, unit: int, dtype: str) -> np.ndarray:
    data = np.asarray(payload, np.uint8)
    return data[:data.size - data.size % unit].view(dtype)


def _evt3_triggers(words: np.ndarray, state: Evt3State) -> TriggerEvents:
    t_us, value = decode_evt3_triggers(words, state)
    return TriggerEvents(t_us, (value & 1).astype(np.uint8), ((value >> 8) & 0xF).astype(np.uint8))


def _decode_libcaer(pairs: np.ndarray, time_base_ns: int) -> Decoded:
    """[data, ts] uint32 pairs -> events; ts is sign-extended like event_camera_codecs."""
    data, ts = pairs[0::2], pairs[1::2].view(np.int32).astype(np.int64)
    rollovers = np.zeros(ts.size, np.int64)
    if ts.size > 1:
        np.cumsum(ts[1:] < ts[:-1], out=rollovers[1:])
    t_us = ts + rollovers * LIBCAER_ROLLOVER_US + time_base_ns // 1000
    x = ((data >> 17) & 0x7FFF).astype(np.uint16)
    y = ((data >> 2) & 0x7FFF).astype(np.uint16)
    p = ((data >> 1) & 1).astype(np.uint8)
    return Decoded(x, y, t_us, p)


def _forward_fill(flags: np.ndarray, values: np.ndarray, before: int) -> np.ndarray:
    """At each word: `values` of the last flagged word at or before it (`before` if none)."""
    idx = np.where(flags, np.arange(flags.size), -1)
    np.maximum.accumulate(idx, out=idx)
    filled = np.take(values, np.maximum(idx, 0)).astype(np.int64)
    filled[idx < 0] = before
    return filled


def _decode_libcaer_cmp(w: np.ndarray, time_base_ns: int, new: CodecState) -> Decoded:
    code, low = w >> 12, (w & 0xFFF).astype(np.int64)
    high = _forward_fill(code == _CMP_TIME_HIGH, low << 12, 0)
    t_rel = high | _forward_fill(code == _CMP_TIME_LOW, low, 0)
    x = _forward_fill(code == _CMP_ADDR_X, low & 0x7FF, new.cmp_x)
    is_base, is_vec = code == _CMP_VECT_BASE_Y, code == _CMP_VECT_8
    # a vector's base: the last VECT_BASE_Y (or the carried base) plus 8 per vector since
    vec_count = np.cumsum(is_vec)
    base_y = _forward_fill(is_base, low & 0x7FF, new.cmp_base_y)
    base_y += 8 * (vec_count - _forward_fill(is_base, vec_count, 0) - 1)
    pol = _forward_fill(is_base, (low >> 11) & 1, new.cmp_pol)
    is_addr_y = code == _CMP_ADDR_Y
    mask = np.where(is_addr_y, 1, np.where(is_vec, low & 0xFF, 0)).astype(np.uint8)
    y0 = np.where(is_addr_y, low & 0x7FF, base_y)
    p0 = np.where(is_addr_y, (low >> 11) & 1, pol)
    word, bit = _set_bits_u8(mask)
    _carry_cmp(new, x, base_y, pol, is_base, is_vec, w)
    t_us = np.take(t_rel, word) + time_base_ns // 1000
    return Decoded(np.take(x, word).astype(np.uint16), (np.take(y0, word) + bit).astype(np.uint16),
                   t_us, np.take(p0, word).astype(np.uint8))


def _carry_cmp(new: CodecState, x, base_y, pol, is_base, is_vec, w) -> None:
    if not w.size:
        return
    new.cmp_x, new.cmp_pol = int(x[-1]), int(pol[-1])
    last_base = np.flatnonzero(is_base)
    start = int(last_base[-1]) if last_base.size else -1
    base = int(w[start] & 0x7FF) if start >= 0 else new.cmp_base_y
    new.cmp_base_y = base + 8 * int(np.count_nonzero(is_vec[start + 1:]))


def _set_bits_u8(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(word index, bit position) of every set bit of the uint8 masks, in order."""
    bits = np.unpackbits(mask, bitorder="little")
    at = np.flatnonzero(bits)
    return at >> 3, (at & 7).astype(np.int64)


def _inside(dec: Decoded, width: int, height: int, new: CodecState) -> Decoded:
    if not width or not height or not len(dec):
        return dec
    ok = (dec.x < width) & (dec.y < height)
    if ok.all():
        return dec
    new.outside += int(ok.size - np.count_nonzero(ok))
    return Decoded(dec.x[ok], dec.y[ok], dec.t_us[ok], dec.p[ok])


def _clamp_time(dec: Decoded, new: CodecState) -> None:
    """Makes time non-decreasing from the running maximum on (in place), counting moved events."""
    if not len(dec):
        return
    t = dec.t_us
    before = t.copy() if new.t_last_us > t[0] or np.any(t[1:] < t[:-1]) else None
    if before is not None:
        t[0] = max(t[0], new.t_last_us)
        np.maximum.accumulate(t, out=t)
        new.clamped += int(np.count_nonzero(t != before))
    new.t_last_us = int(t[-1])
