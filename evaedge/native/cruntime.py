"""ctypes binding of the C library: the C runtime (libevaedge.so on onnxruntime) and its UVG bin
builder.

Mirrors the Python runtime's shapes: `CRuntime(path)` ~ `Runtime`, `CFlowStream` ~ `FlowStream`
(push/advance_to/flush/reset -> list of frames), `CUVGStream` ~ `uvg.UVGStream`. No torch.
The C runtime (CRuntime, CFlowStream) is found at $EVAEDGE_C_LIB or runtime/build/libevaedge.so
(built by scripts/build_c.sh, the bundle for C programs); the UVG builder (CUVGStream, what
`evaedge run` uses) in the native library that the package carries first (native/library.py
gives the order). Also reads the flow dump written by runtime/examples/run_events
(`read_flow_dump`).
"""

from __future__ import annotations

import ctypes as C
import mmap
import os
import sys
from collections import deque
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from evaedge.errors import EvaedgeError
from evaedge.uvg import check_lengths
from evaedge.native import library
from evaedge.native.spin import SPIN_MODES, spin_mode

REPO_ROOT = Path(__file__).resolve().parents[2]
DEFAULT_LIBRARY = REPO_ROOT / "runtime" / "build" / "libevaedge.so"
FLOW_DUMP_MAGIC = b"EVEFLOW1"
NO_FRAME = 9  # EVAEDGE_NO_FRAME: evaedge_stream_next has used up the accepted events (not an error)


class CRuntimeError(EvaedgeError):
    """A C call returned a status other than EVAEDGE_OK; `status` holds its name."""

    def __init__(self, status: str, message: str):
        super().__init__(f"{status}: {message}")
        self.status = status


class _EventsStruct(C.Structure):
    """evaedge_events: pointers into an _EventArrays (const uint16_t *x, *y; const int64_t *t_us;
    const uint8_t *p; as addresses: set from integers, no ctypes pointer objects per call)."""

    _fields_ = [("x", C.c_void_p), ("y", C.c_void_p), ("t_us", C.c_void_p), ("p", C.c_void_p),
                ("count", C.c_size_t)]


class _EventsSummary(C.Structure):
    _fields_ = [("t_min_us", C.c_int64), ("outside", C.c_int32), ("sorted", C.c_int32)]


class _Frame(C.Structure):
    _fields_ = [("ready", C.c_int32), ("bin_in_window", C.c_int32), ("bin_index", C.c_int64),
                ("t_us", C.c_int64), ("window_start_us", C.c_int64), ("step_ns", C.c_int64),
                ("ort_ns", C.c_int64)]


class _RuntimeConfig(C.Structure):
    _fields_ = [("intra_op_threads", C.c_int32), ("allow_spinning", C.c_int32)]


class _ModelInfo(C.Structure):
    _fields_ = [("height", C.c_int32), ("width", C.c_int32), ("size_multiple", C.c_int32),
                ("tau_us", C.c_int64), ("bins_per_window", C.c_int32), ("num_states", C.c_int32),
                ("macs_per_step", C.c_int64), ("normalization", C.c_char_p),
                ("precision", C.c_char_p), ("preset", C.c_char_p)]


class _UvgConfig(C.Structure):
    _fields_ = [("t0_us", C.c_int64), ("tau_us", C.c_int64), ("height", C.c_int32),
                ("width", C.c_int32), ("normalize", C.c_int32)]


def _zeroed_bin(shape: tuple[int, int]) -> np.ndarray:
    """A float32 array of zeros on its own anonymous mapping: the kernel gives its pages zeroed on
    first touch, so the pages a sparse bin leaves at zero cost nothing (np.zeros of a few hundred
    KiB comes from the heap and is memset: every page touched, ~20 frame passes in page faults).
    The mapping goes when the array does (it is the array's base; views' base is the array)."""
    return np.ndarray(shape, np.float32, buffer=mmap.mmap(-1, shape[0] * shape[1] * 4))


def _ref_baselines() -> tuple[int, int]:
    """sys.getrefcount of a _zeroed_bin that only a deque holds, and of its base (the mapping)."""
    d = deque([_zeroed_bin((1, 1))])
    return sys.getrefcount(d[0]), sys.getrefcount(d[0].base)


_HELD_BY_US, _BASE_HELD_BY_ARRAY = _ref_baselines()


def _nobody_else_holds(handed: deque, k: int) -> bool:
    """Whether handed[k] (a bin we handed out) has no reference but the deque's: no name, list,
    view (a view's base is the array), memoryview or tensor on it, nor on its mapping."""
    if sys.getrefcount(handed[k]) > _HELD_BY_US:
        return False
    return handed[k].base is None or sys.getrefcount(handed[k].base) <= _BASE_HELD_BY_ARRAY

_CLOCK = C.CFUNCTYPE(C.c_int64, C.c_int64, C.c_void_p)  # live mode: t_us -> CLOCK_MONOTONIC ns


class _StreamConfig(C.Structure):
    _fields_ = [("has_t0", C.c_int32), ("t0_us", C.c_int64), ("height", C.c_int32),
                ("width", C.c_int32), ("tau_us", C.c_int64), ("bins_per_window", C.c_int32),
                ("backwards_error", C.c_int32), ("live", C.c_int32), ("latency_budget_us", C.c_int64),
                ("clock_ns", _CLOCK), ("clock_user", C.c_void_p)]


_P = C.c_void_p
_SIGNATURES = {
    "evaedge_last_error": (C.c_char_p, []),
    "evaedge_status_name": (C.c_char_p, [C.c_int]),
    "evaedge_version": (C.c_char_p, []),
    "evaedge_ort_version": (C.c_char_p, []),
    "evaedge_runtime_create": (C.c_int, [C.c_char_p, C.POINTER(_RuntimeConfig), C.POINTER(_P)]),
    "evaedge_runtime_destroy": (None, [_P]),
    "evaedge_runtime_info": (C.c_int, [_P, C.POINTER(_ModelInfo)]),
    "evaedge_events_summarize": (C.c_int, [C.POINTER(_EventsStruct), C.c_int32, C.c_int32,
                                           C.POINTER(_EventsSummary)]),
    "evaedge_uvg_create": (C.c_int, [C.POINTER(_UvgConfig), C.POINTER(_P)]),
    "evaedge_uvg_destroy": (None, [_P]),
    "evaedge_uvg_set_zeroed_bins": (C.c_int, [_P, C.c_int]),
    "evaedge_uvg_push": (C.c_int, [_P, C.POINTER(_EventsStruct), C.POINTER(C.c_size_t),
                                   C.POINTER(_Frame), _P, C.c_size_t]),
    "evaedge_uvg_advance_to": (C.c_int, [_P, C.c_int64, C.POINTER(_Frame), _P, C.c_size_t]),
    "evaedge_uvg_flush": (C.c_int, [_P, C.POINTER(_Frame), _P, C.c_size_t]),
    "evaedge_stream_create": (C.c_int, [_P, C.POINTER(_StreamConfig), C.POINTER(_P)]),
    "evaedge_stream_destroy": (None, [_P]),
    "evaedge_stream_flow_shape": (C.c_int, [_P, C.POINTER(C.c_size_t * 3)]),
    "evaedge_stream_push": (C.c_int, [_P, C.POINTER(_EventsStruct), C.POINTER(C.c_size_t),
                                      C.POINTER(_Frame), _P, C.c_size_t]),
    "evaedge_stream_accept": (C.c_int, [_P, C.POINTER(_EventsStruct)]),
    "evaedge_stream_next": (C.c_int, [_P, C.POINTER(_Frame), _P, C.c_size_t]),
    "evaedge_stream_advance_to": (C.c_int, [_P, C.c_int64, C.POINTER(_Frame), _P, C.c_size_t]),
    "evaedge_stream_flush": (C.c_int, [_P, C.POINTER(_Frame), _P, C.c_size_t]),
    "evaedge_stream_reset": (C.c_int, [_P, C.POINTER(C.c_int64)]),
    "evaedge_stream_dropped_bins": (C.c_int64, [_P]),
    "evaedge_stream_step": (C.c_int, [_P, _P, C.c_size_t, C.c_int, C.POINTER(_Frame), _P,
                                      C.c_size_t]),
}
_lib = None
# what the UVG builder needs: in the packaged native library too (no onnxruntime)
_NATIVE = ("evaedge_last_error", "evaedge_status_name", "evaedge_events_summarize", "evaedge_uvg_create",
           "evaedge_uvg_destroy", "evaedge_uvg_set_zeroed_bins", "evaedge_uvg_push", "evaedge_uvg_advance_to",
           "evaedge_uvg_flush")
_native_lib = None


def native_library():
    """The native library with the UVG builder's functions declared (EvaedgeError when none)."""
    global _native_lib
    if _native_lib is None:
        lib = library.native_library()
        if lib is None:
            raise EvaedgeError(f"the native library is {library.native_origin()}: {library.how_to_get()}")
        _native_lib = library.declare(lib, {name: _SIGNATURES[name] for name in _NATIVE})
    return _native_lib


def library_path() -> Path:
    return Path(os.environ.get("EVAEDGE_C_LIB") or DEFAULT_LIBRARY)


def load_library():
    """The loaded libevaedge.so (once per process), with argument types declared."""
    global _lib
    if _lib is None:
        path = library_path()
        if not path.is_file():
            raise EvaedgeError(f"{path}: the C runtime is not built (run scripts/build_c.sh)")
        _lib = library.declare(C.CDLL(str(path)), _SIGNATURES)
    return _lib


def _check(status: int, lib=None) -> None:
    """CRuntimeError for a status other than EVAEDGE_OK, with lib's message (default: the runtime)."""
    if status != 0:
        lib = lib or load_library()
        raise CRuntimeError(lib.evaedge_status_name(status).decode(),
                            lib.evaedge_last_error().decode(errors="replace"))


def versions() -> tuple[str, str]:
    lib = load_library()
    return lib.evaedge_version().decode(), lib.evaedge_ort_version().decode()


@dataclass
class CFrame:
    """One frame from the C stream (flow is a copy, float32 [2,H,W])."""

    t_us: int
    window_start_us: int
    flow: np.ndarray
    bin_index: int  # position in the window, 1 .. N-1
    step_ns: int
    ort_ns: int


def _address(a: np.ndarray) -> int:
    """The address of a contiguous array's data (from_buffer: a third of .ctypes.data's cost)."""
    return C.addressof(C.c_char.from_buffer(a)) if a.flags.writeable else a.ctypes.data


class _EventArrays:
    """Contiguous typed copies of an event chunk, kept alive while C reads them."""

    def __init__(self, x, y, t_us, p):
        self.x = np.ascontiguousarray(x, np.uint16)
        self.y = np.ascontiguousarray(y, np.uint16)
        self.t = np.ascontiguousarray(t_us, np.int64)
        p = np.asarray(p)  # uint8 goes as it is (the C side reads any p > 0 as ON, like uvg.py)
        self.p = np.ascontiguousarray(p if p.dtype == np.uint8 else p > 0, np.uint8)
        check_lengths(self.x, self.y, self.t, self.p)
        self.n = int(self.t.shape[0])
        self._base = tuple(map(_address, (self.x, self.y, self.t, self.p))) if self.n else None

    def summary(self, height: int, width: int) -> _EventsSummary:
        """Whether some event is off a height x width sensor, the earliest time, whether the times
        are sorted: one C pass over the arrays."""
        out, lib = _EventsSummary(), native_library()
        _check(lib.evaedge_events_summarize(C.byref(self.at(0)), width, height, C.byref(out)), lib)
        return out

    def take(self, order: np.ndarray) -> "_EventArrays":
        """The events in this order (indices)."""
        return _EventArrays(self.x[order], self.y[order], self.t[order], self.p[order])

    def at(self, offset: int) -> _EventsStruct:
        if not self._base:
            return _EventsStruct(None, None, None, None, 0)
        x, y, t, p = self._base
        return _EventsStruct(x + 2 * offset, y + 2 * offset, t + 8 * offset, p + offset, self.n - offset)


class _Handle:
    """Owns one C handle: `close()` (idempotent) calls the `_destroy` function named by the subclass."""

    _destroy = ""
    _h = _P()

    def close(self) -> None:
        if self._h:
            getattr(self._lib, self._destroy)(self._h)
            self._h = _P()

    def _ok(self, status: int) -> None:
        _check(status, self._lib)

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):
        self.close()


class _Producer(_Handle):
    """A C handle whose push/advance_to/flush calls fill one output buffer and `_frame` per call;
    subclasses give `_out()` (the call's output arguments) and `_take()` (one result)."""

    _frame: _Frame

    _rest_after_last = True  # call again with no events left after a result (the stream may
    # still give one); the UVG builder gives none then

    def _push(self, call, ev: "_EventArrays") -> list:
        """Push a whole chunk: call again with the rest after every produced result."""
        out, offset = [], 0
        used = C.c_size_t()
        used_ref = C.byref(used)
        while True:
            chunk = ev.at(offset)
            self._ok(call(self._h, C.byref(chunk), used_ref, *self._out()))
            offset += used.value
            if self._frame.ready:
                out.append(self._take())
                if offset >= ev.n and not self._rest_after_last:
                    return out
            elif offset >= ev.n:
                return out

    def _drain(self, call, *args) -> list:
        """Repeat a call while it produces results."""
        out = []
        while True:
            self._ok(call(self._h, *args, *self._out()))
            if not self._frame.ready:
                return out
            out.append(self._take())


def _spin_code(spin: bool | int | str) -> int:
    """The C config's allow_spinning for a Runtime spin mode ("off", "always", "step") or 0/1/2."""
    if isinstance(spin, str):
        return SPIN_MODES.index(spin_mode(spin))
    return int(spin)


class CRuntime(_Handle):
    """A model loaded by the C runtime: `.info` (dict), `.path`; free with close() or `with`."""

    _destroy = "evaedge_runtime_destroy"

    def __init__(self, model_path, threads: int = 0, allow_spinning: bool | int | str = False):
        """allow_spinning: 0/False, 1/True/"always", 2/"step" (while a step runs): Runtime's spin."""
        self._lib = load_library()
        self.path = os.fspath(model_path)
        self._h = _P()
        cfg = _RuntimeConfig(int(threads), _spin_code(allow_spinning))
        _check(self._lib.evaedge_runtime_create(self.path.encode(), C.byref(cfg), C.byref(self._h)))
        info = _ModelInfo()
        _check(self._lib.evaedge_runtime_info(self._h, C.byref(info)))
        self.info = {f: getattr(info, f) for f, _ in _ModelInfo._fields_}
        for key in ("normalization", "precision", "preset"):
            self.info[key] = self.info[key].decode()


class CFlowStream(_Producer):
    """The C stream, with FlowStream's calls: push/advance_to/flush return lists of CFrame."""

    _destroy = "evaedge_stream_destroy"

    def __init__(self, runtime: CRuntime, t0_us: int | None = None, height: int = 0, width: int = 0,
                 tau_us: int | None = None, bins: int | None = None, backwards: str = "reset", *,
                 live: bool = False, latency_budget_s: float | None = None, clock=None):
        """live/latency_budget_s/clock: FlowStream's live mode; clock(t_us) -> perf_counter seconds
        (CLOCK_MONOTONIC on Linux, the C runtime's clock)."""
        self._lib, self.runtime = runtime._lib, runtime
        # the C callback must outlive the stream: kept on self
        self._clock = _CLOCK(lambda t_us, _user: int(clock(t_us) * 1e9)) if clock else _CLOCK()
        cfg = _StreamConfig(int(t0_us is not None), int(t0_us or 0), int(height or 0), int(width or 0),
                            int(tau_us or 0), int(bins or 0), int(backwards == "error"), int(live),
                            int(round((latency_budget_s or 0) * 1e6)), self._clock, None)
        self._h = _P()
        _check(self._lib.evaedge_stream_create(runtime._h, C.byref(cfg), C.byref(self._h)))
        shape = (C.c_size_t * 3)()
        _check(self._lib.evaedge_stream_flow_shape(self._h, C.byref(shape)))
        self.flow_shape = tuple(shape)
        self._flow = np.zeros(self.flow_shape, np.float32)
        self._frame = _Frame()
        self._accepted: _EventArrays | None = None

    @property
    def dropped_bins(self) -> int:
        return int(self._lib.evaedge_stream_dropped_bins(self._h))

    def _out(self):
        return C.byref(self._frame), self._flow.ctypes.data, self._flow.size

    def _take(self) -> CFrame:
        f = self._frame
        return CFrame(f.t_us, f.window_start_us, self._flow.copy(), f.bin_in_window, f.step_ns, f.ort_ns)

    def push(self, x, y, t_us, p) -> list[CFrame]:
        return self._push(self._lib.evaedge_stream_push, _EventArrays(x, y, t_us, p))

    def accept(self, x, y, t_us, p) -> None:
        """evaedge_stream_accept: the chunk is kept alive here until `next()` has taken it all."""
        events = _EventArrays(x, y, t_us, p)
        _check(self._lib.evaedge_stream_accept(self._h, C.byref(events.at(0))))
        self._accepted = events  # only once C holds its pointers (a refused chunk leaves the old one)

    def next(self) -> CFrame | None:
        """evaedge_stream_next: the next frame from the accepted events, None when they are used up."""
        status = self._lib.evaedge_stream_next(self._h, *self._out())
        if status == NO_FRAME:
            self._accepted = None
            return None
        _check(status)
        return self._take()

    def advance_to(self, t_us: int) -> list[CFrame]:
        return self._drain(self._lib.evaedge_stream_advance_to, C.c_int64(int(t_us)))

    def flush(self) -> list[CFrame]:
        return self._drain(self._lib.evaedge_stream_flush)

    def reset(self, t0_us: int | None = None) -> None:
        t0 = None if t0_us is None else C.byref(C.c_int64(int(t0_us)))
        _check(self._lib.evaedge_stream_reset(self._h, t0))

    def step(self, bin: np.ndarray, reset: bool) -> np.ndarray:
        """Low level: one step on a caller-built bin [H,W] (the stream's recurrent state moves on)."""
        b = np.ascontiguousarray(bin, np.float32)
        _check(self._lib.evaedge_stream_step(self._h, b.ctypes.data, b.size, int(bool(reset)),
                                             *self._out()))
        return self._flow.copy()


class CUVGStream(_Producer):
    """The C UVG builder with UVGStream's calls: push/advance_to/flush -> [(t_us, bin [H,W])]."""

    _destroy = "evaedge_uvg_destroy"
    _rest_after_last = False  # evaedge_uvg_push completes a bin only on an event

    def __init__(self, t0_us: int, tau_us: int, height: int, width: int, normalize: str = "bin"):
        self._lib = native_library()
        modes = {"bin": 0, "none": 1}
        if normalize not in modes:
            raise ValueError(f"normalize must be 'bin' or 'none', got {normalize!r}")
        cfg = _UvgConfig(int(t0_us), int(tau_us), int(height), int(width), modes[normalize])
        self._h = _P()
        self._ok(self._lib.evaedge_uvg_create(C.byref(cfg), C.byref(self._h)))
        self._shape = (int(height), int(width))
        self._bin: np.ndarray | None = None  # where C writes the next bin (every value of it)
        self._bin_out: tuple = ()  # _out() for it
        self._handed: deque[np.ndarray] = deque(maxlen=self._RECYCLE)
        self._zeroed = False  # the builder's evaedge_uvg_set_zeroed_bins setting
        self._frame = _Frame()

    # C writes each bin straight into the array that is handed out (no copy), and a bin handed
    # out is never written again while anything can see it. The next bin goes into one that was
    # handed out and that nobody holds any more (its pages are mapped: C clears and writes it), or
    # else into a fresh zeroed mapping (_zeroed_bin: C writes only a sparse bin's non-zeros).
    _RECYCLE = 4  # handed-out arrays watched for reuse

    def _next_array(self) -> np.ndarray:
        handed = self._handed
        for k in range(len(handed) - 1, -1, -1):  # the latest first: its memory is the warmest
            if _nobody_else_holds(handed, k):
                a = handed[k]
                del handed[k]
                self._set_zeroed(False)
                return a
        self._set_zeroed(True)
        return _zeroed_bin(self._shape)

    def _set_zeroed(self, zeroed: bool) -> None:
        if zeroed != self._zeroed:
            self._ok(self._lib.evaedge_uvg_set_zeroed_bins(self._h, int(zeroed)))
            self._zeroed = zeroed

    def _out(self):
        if self._bin is None:
            self._bin = self._next_array()
            self._bin_out = (C.byref(self._frame), _address(self._bin), self._bin.size)
        return self._bin_out

    def _take(self) -> tuple[int, np.ndarray]:
        out, self._bin, self._bin_out = self._bin, None, ()
        self._handed.append(out)
        return self._frame.t_us, out

    def push(self, x, y, t_us, p) -> list[tuple[int, np.ndarray]]:
        return self.push_arrays(_EventArrays(x, y, t_us, p))

    def push_arrays(self, ev: _EventArrays) -> list[tuple[int, np.ndarray]]:
        """push() of events already in C's types (uvg_native checks them on the way)."""
        return self._push(self._lib.evaedge_uvg_push, ev)

    def advance_to(self, t_us: int):
        return self._drain(self._lib.evaedge_uvg_advance_to, C.c_int64(int(t_us)))

    def flush(self):
        return self._drain(self._lib.evaedge_uvg_flush)


@dataclass
class FlowDump:
    flow: np.ndarray  # float32 [K,2,H,W]
    t_us: np.ndarray  # int64 [K]
    window_start_us: np.ndarray  # int64 [K]


def read_flow_dump(path) -> FlowDump:
    """Read run_events' output: b"EVEFLOW1", uint32 H, uint32 W, uint64 K, then K records of
    (int64 t_us, int64 window_start_us, float32 flow[2][H][W]), little-endian."""
    path = os.fspath(path)
    with open(path, "rb") as f:
        head = f.read(24)
        if len(head) < 24 or head[:8] != FLOW_DUMP_MAGIC:
            raise EvaedgeError(f"{path}: not an evaedge flow dump (magic {FLOW_DUMP_MAGIC!r})")
        h, w = (int(v) for v in np.frombuffer(head, "<u4", 2, 8))
        k = int(np.frombuffer(head, "<u8", 1, 16)[0])
        rec = np.dtype([("t_us", "<i8"), ("window_start_us", "<i8"), ("flow", "<f4", (2, h, w))])
        data = np.fromfile(f, rec, k)
    if data.shape[0] != k:
        raise EvaedgeError(f"{path}: truncated ({data.shape[0]} of {k} frames)")
    return FlowDump(data["flow"], data["t_us"], data["window_start_us"])
