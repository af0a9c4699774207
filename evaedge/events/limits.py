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


def check_event_times(path: str, t_us: np.ndarray, where: str) -> None:
    """Every time in range (t_us sorted: checking its ends is enough)."""
    if t_us.size and (int(t_us[0]) < -MAX_ABS_TIME_US or int(t_us[-1]) > MAX_ABS_TIME_US):
        bad = int(t_us[0]) if int(t_us[0]) < -MAX_ABS_TIME_US else int(t_us[-1])
        raise EvaedgeError(f"{path}: event time {bad} µs is out of range ({where}; "
                           f"|t| <= 2^62 µs)")


def parse_int(path: str, text: str | None, what: str) -> int:
    """A decimal integer field of a header; an EvaedgeError for 'abc', '1e3', '²' or ''."""
    value = (text or "").strip()
    if not value.isascii() or not value.lstrip("+-").isdigit():
        raise EvaedgeError(f"{path}: {what} {text!r} is not an integer")
    return int(value)
