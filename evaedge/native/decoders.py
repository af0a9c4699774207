"""The native event-file decoders (runtime/src/decode.c) for the readers of evaedge.events: EVT 3.0,
EVT 2.0, DAT records and AEDAT 4 event structs, one pass over the words writing the events
straight into the output columns (given, or allocated here for an upper bound of the events).

States go in and out as tuples of ints in the field order of the readers' state dataclasses
(Evt3State, Evt2State, DatState). The events are those of the numpy decoders, bit for bit
(tests/test_native_readers.py). `available()` is False without the native library
(evaedge/native/library.py); the readers then use their numpy decoders.
"""

from __future__ import annotations

import ctypes as C

import numpy as np

from evaedge.errors import EvaedgeError
from evaedge.native.library import declare, native_library

Columns = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]  # x, y (uint16), t_us (int64), p (uint8)
COLUMN_TYPES = (np.uint16, np.uint16, np.int64, np.uint8)


class _Columns(C.Structure):
    _fields_ = [("x", C.c_void_p), ("y", C.c_void_p), ("t_us", C.c_void_p), ("p", C.c_void_p),
                ("capacity", C.c_size_t)]


def _state_type(n: int):
    return type(f"_State{n}", (C.Structure,), {"_fields_": [(f"f{i}", C.c_int64) for i in range(n)]})


_Evt3State, _Evt2State, _DatState = _state_type(8), _state_type(4), _state_type(3)


class _Aedat4Report(C.Structure):
    _fields_ = [("max_back_us", C.c_int64), ("min_x", C.c_int32), ("min_y", C.c_int32),
                ("max_on", C.c_int32)]


_P, _SIZE, _STATUS = C.c_void_p, C.c_size_t, C.c_int
_SIZE_P = C.POINTER(C.c_size_t)
_SIGNATURES = {
    "evaedge_last_error": (C.c_char_p, []),
    "evaedge_first_decrease": (_SIZE, [_P, _SIZE]),
    "evaedge_evt3_bound": (_SIZE, [_P, _SIZE]),
    "evaedge_evt3_decode": (_STATUS, [_P, _SIZE, C.POINTER(_Evt3State), C.POINTER(_Columns), _SIZE_P]),
    "evaedge_evt2_decode": (_STATUS, [_P, _SIZE, C.POINTER(_Evt2State), C.POINTER(_Columns), _SIZE_P]),
    "evaedge_dat_decode": (_STATUS, [_P, _SIZE, C.c_int, C.POINTER(_DatState), C.POINTER(_Columns),
                                     _SIZE_P]),
    "evaedge_aedat4_decode": (_STATUS, [_P, _SIZE, C.c_int64, C.POINTER(_Columns),
                                        C.POINTER(_Aedat4Report)]),
    "evaedge_aedat4_lz4_count": (_STATUS, [_P, _P, _SIZE, _SIZE, _SIZE_P]),
    "evaedge_aedat4_lz4_decode": (_STATUS, [_P, _P, _SIZE, C.c_int64, _SIZE, C.POINTER(_Columns),
                                            C.POINTER(_Aedat4Report), _SIZE_P]),
}
_NOT_TAKEN = 8  # EVAEDGE_ERR_EVENTS from the LZ4 packet decoders: a packet for Python to decode
_lib: C.CDLL | None = None


def available() -> bool:
    """Whether the native decoders can be used."""
    return _library() is not None


def _library() -> C.CDLL | None:
    global _lib
    if _lib is None:
        lib = native_library()
        _lib = declare(lib, _SIGNATURES) if lib is not None else None
    return _lib


def empty_columns(n: int) -> Columns:
    return tuple(np.empty(n, dtype) for dtype in COLUMN_TYPES)


def _columns(out: Columns) -> _Columns:
    return _Columns(*(c.ctypes.data for c in out), int(out[2].shape[0]))


def _words(words: np.ndarray, dtype: str) -> np.ndarray:
    return np.ascontiguousarray(words, dtype=dtype)


def _call(fn, *args) -> None:
    status = fn(*args)
    if status != 0:  # a bound too small, or a NULL: a bug of the caller, not of the file
        raise EvaedgeError(f"native decoder: {_library().evaedge_last_error().decode(errors='replace')}")


def _head(out: Columns, n: int) -> Columns:
    return tuple(c[:n] for c in out)


def first_decrease(t_us: np.ndarray) -> int:
    """The first index whose time is below the one before (len(t_us) when none): one pass."""
    t = np.ascontiguousarray(t_us, np.int64)
    return int(_library().evaedge_first_decrease(t.ctypes.data, t.size))


def evt3_bound(words: np.ndarray) -> int:
    """How many events the EVT 3.0 words hold at most (ADDR_X words plus the vectors' set bits)."""
    w = _words(words, "<u2")
    return int(_library().evaedge_evt3_bound(w.ctypes.data, w.size))


def decode_evt3(words: np.ndarray, state: tuple, out: Columns | None = None) -> tuple[Columns, tuple]:
    w = _words(words, "<u2")
    out = empty_columns(evt3_bound(w)) if out is None else out
    s, n = _Evt3State(*state), C.c_size_t()
    _call(_library().evaedge_evt3_decode, w.ctypes.data, w.size, C.byref(s), C.byref(_columns(out)),
          C.byref(n))
    return _head(out, n.value), tuple(getattr(s, f) for f, _ in s._fields_)


def decode_evt2(words: np.ndarray, state: tuple, out: Columns | None = None) -> tuple[Columns, tuple]:
    w = _words(words, "<u4")
    out = empty_columns(w.size) if out is None else out  # one event per word at most
    s, n = _Evt2State(*state), C.c_size_t()
    _call(_library().evaedge_evt2_decode, w.ctypes.data, w.size, C.byref(s), C.byref(_columns(out)),
          C.byref(n))
    return _head(out, n.value), tuple(getattr(s, f) for f, _ in s._fields_)


def decode_dat(records: np.ndarray, version: int, state: tuple,
               out: Columns | None = None) -> tuple[Columns, tuple]:
    """records: the {uint32 t, uint32 data} records (a structured or uint32 array, contiguous)."""
    r = np.ascontiguousarray(records)
    count = r.nbytes // 8
    out = empty_columns(count) if out is None else out
    s, n = _DatState(*state), C.c_size_t()
    _call(_library().evaedge_dat_decode, r.ctypes.data, count, int(version), C.byref(s),
          C.byref(_columns(out)), C.byref(n))
    return _head(out, n.value), tuple(getattr(s, f) for f, _ in s._fields_)


def decode_aedat4(structs: np.ndarray, count: int, t_before_us: int,
                  out: Columns | None = None) -> tuple[Columns, _Aedat4Report]:
    """structs: the bytes of `count` 16-byte Event structs (contiguous); times clamped to the
    running maximum from t_before_us. The report has the largest step back, the smallest
    coordinates and the largest polarity byte, for the reader's checks."""
    events = np.ascontiguousarray(structs)
    if events.nbytes < 16 * count:
        raise ValueError(f"{events.nbytes} bytes hold fewer than {count} events")
    out = empty_columns(count) if out is None else out
    report = _Aedat4Report()
    address = events.ctypes.data if count else None
    _call(_library().evaedge_aedat4_decode, address, count, int(t_before_us), C.byref(_columns(out)),
          C.byref(report))
    return _head(out, count), report


def _packed(packets: list[bytes]) -> tuple[bytes, np.ndarray]:
    """The packets back to back and the offsets of each (and of the end)."""
    offsets = np.zeros(len(packets) + 1, np.uint64)
    np.cumsum([len(p) for p in packets], out=offsets[1:])
    return b"".join(packets), offsets


def aedat4_lz4_count(packets: list[bytes], max_payload: int) -> int | None:
    """The events that these LZ4-compressed EventPackets announce; None when one of them is not
    one this decoder takes (see runtime/src/lz4_packets.c)."""
    data, offsets = _packed(packets)
    events = C.c_size_t()
    status = _library().evaedge_aedat4_lz4_count(data, offsets.ctypes.data, len(packets), max_payload,
                                                 C.byref(events))
    if status == _NOT_TAKEN:
        return None
    _call(lambda: status)
    return events.value


def decode_aedat4_lz4(packets: list[bytes], t_before_us: int, max_payload: int,
                      out: Columns) -> tuple[Columns, _Aedat4Report] | None:
    """The events of consecutive LZ4-compressed EventPackets into out's head (room for all: see
    aedat4_lz4_count), as decode_aedat4; None when a packet is not one this decoder takes."""
    data, offsets = _packed(packets)
    report, n = _Aedat4Report(), C.c_size_t()
    status = _library().evaedge_aedat4_lz4_decode(data, offsets.ctypes.data, len(packets), int(t_before_us),
                                                  max_payload, C.byref(_columns(out)), C.byref(report),
                                                  C.byref(n))
    if status == _NOT_TAKEN:
        return None
    _call(lambda: status)
    return _head(out, n.value), report
