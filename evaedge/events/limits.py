"""Bounds every reader enforces on what a file declares, so a corrupt header cannot make us
allocate by its word (memory is bounded by the events, not by a header) and times stay exact.

- Sensor size: at most MAX_SENSOR_SIDE pixels per side (the largest event sensors today are
  1280×720; 8192 leaves room). A declared or data-derived size beyond it is an error.
- Time: event times (after any header offset is added) lie in [-MAX_ABS_TIME_US, MAX_ABS_TIME_US]
  (2^62 µs ≈ 146,000 years), so `t + 1`, `t + window` and differences never overflow int64 and
  never go through floats.
"""

from __future__ import annotations

import numpy as np

from evaedge.errors import EvaedgeError
from evaedge.native import decoders

MAX_SENSOR_SIDE = 8192
MAX_ABS_TIME_US = 1 << 62

# what h5py / the HDF5 library raise on corrupt internals (besides OSError)
H5_ERRORS = (OSError, RuntimeError, KeyError, ValueError, TypeError, AttributeError, IndexError,
             OverflowError, SystemError)


def check_sensor_size(path: str, width: int, height: int, origin: str) -> tuple[int, int]:
    """(width, height) if 1 <= side <= MAX_SENSOR_SIDE, else an EvaedgeError naming `origin`."""
    if not (1 <= width <= MAX_SENSOR_SIDE and 1 <= height <= MAX_SENSOR_SIDE):
        raise EvaedgeError(f"{path}: sensor size {width}x{height} from the {origin} is outside "
                           f"1..{MAX_SENSOR_SIDE} pixels per side (corrupt header?)")
    return int(width), int(height)


def check_time_offset(path: str, offset_us: int, what: str) -> int:
    """A time origin a reader adds to every event: bounded so the sums stay exact."""
    if not -MAX_ABS_TIME_US <= offset_us <= MAX_ABS_TIME_US:
        raise EvaedgeError(f"{path}: {what} = {offset_us} µs is out of range "
                           f"(|t| <= 2^62 µs)")
    return int(offset_us)


def check_event_times(path: str, t_us: np.ndarray, where: str = "", first: int = 0) -> None:
    """Every time in range, naming the first event out of it (numbered from `first`). Both
    extremes are checked, not the ends: a block whose last record is -2^63 is not sorted."""
    if not t_us.size:
        return
    lo, hi = int(t_us.min()), int(t_us.max())
    if lo < -MAX_ABS_TIME_US or hi > MAX_ABS_TIME_US:
        bad = lo if lo < -MAX_ABS_TIME_US else hi
        at = first + int(np.flatnonzero(t_us == bad)[0])
        raise EvaedgeError(f"{path}: event time {bad} µs is out of range ({where + ', ' if where else ''}event {at}; "
                           f"|t| <= 2^62 µs)")


def first_decrease(t_us: np.ndarray, before: int | None = None) -> int | None:
    """Index of the first time earlier than the one before it (for index 0: than `before`), or
    None. Compares instead of np.diff, whose int64 differences wrap (2^62 - (-2^63) > 0)."""
    if not t_us.size:
        return None
    if before is not None and int(t_us[0]) < before:
        return 0
    if decoders.available():  # one pass in C, no temporary arrays
        at = decoders.first_decrease(t_us)
        return at if at < len(t_us) else None
    back = np.flatnonzero(t_us[1:] < t_us[:-1])
    return int(back[0]) + 1 if back.size else None


def check_time_order(path: str, t_us: np.ndarray, before: int | None, first: int) -> None:
    """An EvaedgeError naming the first event (numbered from the file's start: `first` is the
    number of t_us[0]) whose time is earlier than the one before it."""
    at = first_decrease(t_us, before)
    if at is None:
        return
    prev = before if at == 0 else int(t_us[at - 1])
    raise EvaedgeError(f"{path}: event time decreases at event {first + at} "
                       f"({prev} -> {int(t_us[at])} µs)")


def parse_int(path: str, text: str | None, what: str) -> int:
    """A decimal integer field of a header; an EvaedgeError for 'abc', '1e3', '²' or ''."""
    value = (text or "").strip()
    if not value.isascii() or not value.lstrip("+-").isdigit():
        raise EvaedgeError(f"{path}: {what} {text!r} is not an integer")
    return int(value)
