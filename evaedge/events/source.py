"""The chunked, time-addressed reading interface every reader implements."""

from __future__ import annotations

from typing import Iterator

from .array import EventArray


class EventSource:
    """An open recording. Subclasses set width, height, t_start_us, t_end_us, num_events, path
    and implement `read(t0_us, t1_us)`; chunks() then comes for free and memory stays bounded."""

    path: str
    width: int
    height: int
    t_start_us: int  # time of the first event (absolute µs)
    t_end_us: int  # time of the last event + 1
    num_events: int

    def read(self, t0_us: int, t1_us: int) -> EventArray:
        """Events with t0 <= t < t1."""
        raise NotImplementedError

    def chunks(self, duration_us: int, start_us: int | None = None,
               end_us: int | None = None) -> Iterator[EventArray]:
        """Consecutive [t, t + duration) slices from start_us (default: first event) to end_us."""
        if duration_us <= 0:
            raise ValueError("chunk duration must be positive")
        t = self.t_start_us if start_us is None else start_us
        end = self.t_end_us if end_us is None else end_us
        while t < end:
            yield self.read(t, min(t + duration_us, end))
            t += duration_us

    def read_all(self) -> EventArray:
        return self.read(self.t_start_us, self.t_end_us)

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()
