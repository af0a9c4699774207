"""The chunked, time-addressed reading interface every reader implements."""

from __future__ import annotations

from typing import Iterator

from evaedge.errors import EvaedgeError
from evaedge.events.array import EventArray
from evaedge.events.limits import check_sensor_size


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

    def next_time_us(self, t_us: int) -> int | None:
        """Time of the first event at or after t_us, None if there is none. This default cannot
        tell and answers t_us itself, so chunks() then skips nothing."""
        return t_us

    def chunks(self, duration_us: int, start_us: int | None = None,
               end_us: int | None = None) -> Iterator[EventArray]:
        """Consecutive [t, t + duration) slices from start_us (default: first event) to end_us.
        After an empty slice, the slices jump (on the same grid) to the next event, so one event
        years after the others costs one read, not one per empty slice."""
        if duration_us <= 0:
            raise ValueError("chunk duration must be positive")
        t = self.t_start_us if start_us is None else start_us
        end = self.t_end_us if end_us is None else end_us
        while t < end:
            chunk = self.read(t, min(t + duration_us, end))
            yield chunk
            t = skip_empty(self, t + duration_us, duration_us, end) if len(chunk) == 0 \
                else t + duration_us

    def given_size(self, width: int, height: int) -> None:
        """A size the user gave (--size) for a recording that carries none: formats that know
        their coordinates' range (ScannedSource) check it; the others only accept their own."""
        if (width, height) != (self.width, self.height):
            raise EvaedgeError(f"{self.path}: --size {width}x{height}, but the recording declares "
                               f"{self.width}x{self.height}")

    def read_all(self) -> EventArray:
        return self.read(self.t_start_us, self.t_end_us)

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def set_sensor_size(source: EventSource, width: int, height: int) -> None:
    """`source` read on a width x height sensor (--size); EvaedgeError if its events leave it."""
    check_sensor_size(source.path, width, height, "--size option")
    source.given_size(int(width), int(height))


def skip_empty(source: EventSource, t_us: int, step_us: int, end_us: int) -> int:
    """The grid point t_us + k·step_us (k >= 0) of the slice holding the next event after an empty
    slice; end_us when no event is left."""
    nxt = source.next_time_us(t_us)
    if nxt is None:
        return max(t_us, end_us)
    if nxt <= t_us:
        return t_us
    return t_us + (nxt - t_us) // step_us * step_us
