"""The event array: x, y, t_us (int64, absolute µs), p (0/1), with the sensor size."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class EventArray:
    """Events in time order. x/y are integer pixels (uint16) or float32 (rectified coordinates)."""

    x: np.ndarray
    y: np.ndarray
    t_us: np.ndarray  # int64, absolute microseconds
    p: np.ndarray  # uint8, 0 = OFF, 1 = ON
    width: int
    height: int

    def __len__(self) -> int:
        return int(self.t_us.shape[0])

    def __getitem__(self, index) -> "EventArray":
        return EventArray(self.x[index], self.y[index], self.t_us[index], self.p[index],
                          self.width, self.height)

    @classmethod
    def empty(cls, width: int, height: int) -> "EventArray":
        return cls(np.zeros(0, np.uint16), np.zeros(0, np.uint16), np.zeros(0, np.int64),
                   np.zeros(0, np.uint8), width, height)

    @classmethod
    def concatenate(cls, parts: list["EventArray"], width: int, height: int) -> "EventArray":
        if not parts:
            return cls.empty(width, height)
        return cls(*(np.concatenate([getattr(a, f) for a in parts]) for f in ("x", "y", "t_us", "p")),
                   width, height)

    def time_slice(self, t0_us: int, t1_us: int) -> "EventArray":
        """Events with t0 <= t < t1 (the array must be sorted by time)."""
        lo, hi = np.searchsorted(self.t_us, [t0_us, t1_us], side="left")
        return self[lo:hi]
