"""Event recordings: the array type, chunked readers for each format, writers, the synthetic generator.

`read_events(path)` loads a whole (small) file; `open_events(path)` gives a chunked EventSource.
"""

from evaedge.events.array import EventArray
from evaedge.events.source import EventSource
from evaedge.events.registry import open_events, read_events

__all__ = ["EventArray", "EventSource", "open_events", "read_events"]
