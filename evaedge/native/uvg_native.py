"""The streaming UVG on the C builder (the native library: the package's own, compiled by
`pip install .`, see native/library.py), behind UVGStream's calls.

Why: numpy pays a fixed cost per call, and a bin takes some 30 calls (accumulate, sort the touched
pixels, normalise, emit), which dominates at small sensors; the C builder does the same arithmetic
in one pass over the events, and writes a bin with few events visiting only its pixels that got
some, straight into the array handed out: several times fewer frame passes per bin
(benchmarks/bench_uvg_fixed.py measures both; figures in docs/benchmarks.md). Its bins are bit for
bit those of evaedge.uvg.UVGStream (both follow the arithmetic the uvg module documents; tests hold
it), so the choice changes speed only.

`uvg_stream(..., builder="auto")` returns the C builder when the library loads and the Python one
otherwise; EVAEDGE_UVG=numpy|c|auto overrides "auto" (e.g. to compare them).
"""

from __future__ import annotations

import os

import numpy as np

from evaedge.errors import EvaedgeError
from evaedge.native import library
from evaedge.uvg import UVGStream, check_late_events, checked_events, first_bin_at_or_after, off_sensor

BUILDERS = ("auto", "c", "numpy")
_native_ok: bool | None = None  # auto: did the library load (asked once per process)


def _binding():
    """evaedge.native.cruntime, the ctypes binding of libevaedge.so."""
    from evaedge.native import cruntime  # lazy: the binding loads only once the C builder is asked for

    return cruntime


def native_available() -> bool:
    """Whether the C builder can be used (the native library found and loadable)."""
    global _native_ok
    if _native_ok is None:
        try:
            _binding().native_library()
            _native_ok = True
        except (EvaedgeError, OSError):
            _native_ok = False
    return _native_ok


def describe_builder(builder: str) -> str:
    """What `evaedge profile` / `run --profile` print for the builder in use: where the C one
    comes from, or how to get it."""
    if builder == "c":
        return f"c ({library.native_origin()})"
    if native_available():
        return "numpy (chosen by EVAEDGE_UVG; the C builder is there)"
    return f"numpy (no native library, {library.native_origin()}: {library.how_to_get()})"


def resolve_builder(builder: str = "auto") -> str:
    """"c" or "numpy" for a requested builder (auto: the environment's EVAEDGE_UVG, then C if built)."""
    if builder == "auto":
        builder = os.environ.get("EVAEDGE_UVG", "auto").strip().lower() or "auto"
    if builder not in BUILDERS:
        raise EvaedgeError(f"unknown UVG builder {builder!r} (EVAEDGE_UVG): use one of {', '.join(BUILDERS)}")
    if builder == "auto":
        return "c" if native_available() else "numpy"
    if builder == "c" and not native_available():
        raise EvaedgeError(f"the C UVG builder needs the native library ({library.native_origin()}): "
                           f"{library.how_to_get()}")
    return builder


def uvg_stream(t0_us: int, tau_us: int, height: int, width: int, normalize: str = "bin",
               builder: str = "auto"):
    """A streaming UVG builder: NativeUVGStream or UVGStream (same calls, same bins)."""
    cls = NativeUVGStream if resolve_builder(builder) == "c" else UVGStream
    return cls(t0_us, tau_us, height, width, normalize=normalize)


class NativeUVGStream:
    """UVGStream's interface (push/advance_to/flush -> [(t_j, bin)], next_bin_t_us, drop_until) on
    the C builder. Integer event coordinates only (what every reader gives)."""

    builder = "c"

    def __init__(self, t0_us: int, tau_us: int, height: int, width: int, normalize: str = "bin"):
        cruntime = _binding()
        self._c = cruntime.CUVGStream(t0_us, tau_us, height, width, normalize)
        self._event_arrays = cruntime._EventArrays
        self.t0_us, self.tau_us = int(t0_us), int(tau_us)
        self.height, self.width = int(height), int(width)
        self.normalize = normalize
        self._next = 0  # index of the next bin to emit
        self._drop_before = 0

    @property
    def next_bin_t_us(self) -> int:
        return self.t0_us + self._next * self.tau_us

    def drop_until(self, t_us: int) -> None:
        """Bins centred before t_us are discarded when they close (the C builder still forms them:
        a few frame passes, not the numpy builder's cost)."""
        self._drop_before = max(self._drop_before, first_bin_at_or_after(t_us, self.t0_us, self.tau_us))

    def push(self, x, y, t_us, p) -> list[tuple[int, np.ndarray]]:
        events = self._checked(x, y, t_us, p)
        return [] if events is None else self._kept(self._c.push_arrays(events))

    def _checked(self, x, y, t_us, p):
        """checked_events' checks and sort, on the arrays handed to C, or None for no events.
        uint16 coordinates (what the readers give) are checked by one C pass (evaedge_events_
        summarize), several times faster than numpy's four passes and calls."""
        x, y = np.asarray(x), np.asarray(y)
        if x.size == y.size == np.size(t_us) == np.size(p) == 0:
            return None  # an empty push, whatever its dtypes (e.g. empty lists)
        if x.dtype.kind not in "iu" or y.dtype.kind not in "iu":
            raise ValueError("the C UVG builder takes integer coordinates (use UVGStream for float ones)")
        if x.dtype != np.uint16 or y.dtype != np.uint16:  # the conversion could wrap: numpy checks
            events = checked_events(self, x, y, t_us, p)
            return None if events is None else self._event_arrays(*events)
        ev = self._event_arrays(x, y, t_us, p)  # not empty: an empty push returned above
        summary = ev.summary(self.height, self.width)
        if summary.outside:
            raise off_sensor(self.height, self.width)
        if self._next and summary.t_min_us < self.next_bin_t_us:
            check_late_events(ev.t, self._next, self.next_bin_t_us, self.t0_us, self.tau_us)
        return ev if summary.sorted else ev.take(np.argsort(ev.t, kind="stable"))

    def advance_to(self, t_us: int) -> list[tuple[int, np.ndarray]]:
        return self._kept(self._c.advance_to(int(t_us)))

    def flush(self) -> list[tuple[int, np.ndarray]]:
        return self._kept(self._c.flush())

    def close(self) -> None:
        self._c.close()

    def _kept(self, bins: list[tuple[int, np.ndarray]]) -> list[tuple[int, np.ndarray]]:
        out = []
        for t_j, b in bins:
            if self._next >= self._drop_before:
                out.append((int(t_j), b))
            self._next += 1
        return out
