"""Units at the CLI edge: durations ("5ms" -> 5000 µs; time is int64 microseconds everywhere
else) and MAC counts as people read them ("1.23 GMAC").

>>> parse_duration("5ms")
5000
>>> parse_duration("500us")
500
>>> parse_duration("0.1s")
100000
>>> parse_duration(250)
250
>>> parse_duration("5")
Traceback (most recent call last):
ValueError: duration '5' has no unit: write e.g. 5ms (or 5us, 5s)
>>> format_duration(5000)
'5ms'
>>> format_macs(1_234_000_000)
'1.23 GMAC'
"""

from __future__ import annotations

import re

_UNIT_TO_US = {"us": 1, "µs": 1, "ms": 1000, "s": 1_000_000}
_PATTERN = re.compile(r"^\s*([0-9]*\.?[0-9]+)\s*(us|µs|ms|s)?\s*$")
# the bin spacings a model or a run accepts: beyond them a "τ" is a typo or a corrupt file (below
# 100 µs a bin holds a handful of events, and a run costs one model step per 100 µs of recording)
MIN_TAU_US = 100
MAX_TAU_US = 10_000_000


def parse_duration(text: str | int) -> int:
    """Parse "5ms", "500us" or "0.1s" into integer microseconds (an int passes through as µs).
    Text needs its unit: a bare "5" is an error that suggests "5ms" (it is not silently 5 µs)."""
    if isinstance(text, int):
        return text
    match = _PATTERN.match(str(text))
    if not match:
        raise ValueError(f"cannot read duration {text!r}: use e.g. 5ms, 500us or 0.1s")
    if match.group(2) is None:
        number = match.group(1)
        raise ValueError(f"duration {text!r} has no unit: write e.g. {number}ms (or {number}us, "
                         f"{number}s)")
    value = float(match.group(1)) * _UNIT_TO_US[match.group(2)]
    if value != round(value):
        raise ValueError(f"duration {text!r} is not a whole number of microseconds")
    return int(round(value))


def format_duration(us: int) -> str:
    """Shortest exact spelling of a duration in µs."""
    for unit, scale in (("s", 1_000_000), ("ms", 1000)):
        if us and us % scale == 0:
            return f"{us // scale}{unit}"
    return f"{us}us"


def format_macs(macs: int) -> str:
    """A MAC count in GMAC (from 1e9) or MMAC, two decimals."""
    return f"{macs / 1e9:.2f} GMAC" if macs >= 1e9 else f"{macs / 1e6:.2f} MMAC"
