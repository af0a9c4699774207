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
    "evaedge_evt3_bound": (_SIZE, [_P, _SIZE]),
    "evaedge_evt3_decode": (_STATUS, [_P, _SIZE, C.POINTER(_Evt3State), C.POINTER(_Columns), _SIZE_P]),
    "evaedge_evt2_decode": (_STATUS, [_P, _SIZE, C.POINTER(_Evt2State), C.POINTER(_Columns), _SIZE_P]),
    "evaedge_dat_decode": (_STATUS, [_P, _SIZE, C.c_int, C.POINTER(_DatState), C.POINTER(_Columns),
                                     _SIZE_P]),
    "evaedge_aedat4_decode": (_STATUS, [_P, _SIZE, C.c_int64, C.POINTER(_Columns),
                                        C.POINTER(_Aedat4Report)]),
}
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


def decode_aedat4(events: np.ndarray, t_before_us: int,
                  out: Columns | None = None) -> tuple[Columns, _Aedat4Report]:
    """events: the packet's 16-byte Event structs (a view into the decompressed payload); times
    clamped to the running maximum from t_before_us. The report has the largest step back, the
    smallest coordinates and the largest polarity byte, for the reader's checks."""
    count = int(events.shape[0])
    out = empty_columns(count) if out is None else out
    report = _Aedat4Report()
    address = events.ctypes.data if count else None
    _call(_library().evaedge_aedat4_decode, address, count, int(t_before_us), C.byref(_columns(out)),
          C.byref(report))
    return _head(out, count), report
