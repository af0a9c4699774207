"""The DSEC event layout: reader (chunked, random access by time) and writers.

Layout (uzh-rpg/DSEC `eventslicer.py`): `events/x` uint16, `events/y` uint16, `events/p` uint8 (0/1),
`events/t` uint32 µs relative to the scalar dataset `t_offset` (int64 µs, added to get absolute
time), and `ms_to_idx` uint64 where `ms_to_idx[k]` is the index of the first event with
t >= 1000·k. Real DSEC files are Blosc-compressed: `hdf5plugin` must be imported before h5py opens
them, which this module does.

Worked example of the index: relative times t = [0, 10, 1500, 1500, 3200] give
ms_to_idx = [0, 2, 4, 4, 5] (ms 0 starts at event 0, ms 1 at event 2 (t=1500), ms 2 and 3 at event 4
(t=3200), and the terminal entry ms 4 = 5 events: none left). To find the first event with
t >= r, look up a = ms_to_idx[r // 1000] and b = ms_to_idx[r // 1000 + 1]: the answer lies in
[a, b], so only t[a:b] (one millisecond of events) is read and searched. A whole file never loads.
"""

from __future__ import annotations

import contextlib
import os

import hdf5plugin  # noqa: F401  (registers the Blosc filter before h5py opens a file)
import h5py
import numpy as np

from evaedge.errors import EvaedgeError
from evaedge.fileio import AtomicOutput
from evaedge.events.array import EventArray
from evaedge.events.limits import (H5_ERRORS, check_event_times, check_sensor_size, check_time_offset,
                                   check_time_order, first_decrease)
from evaedge.events.source import EventSource

DSEC_WIDTH, DSEC_HEIGHT = 640, 480
_FIELDS = ("x", "y", "p", "t")
_SCAN_BLOCK = 1 << 20  # events per block when validating: bounded memory on multi-GB files
_BISECT_SPAN = 1 << 16  # below this many candidate events, read them and searchsorted
_CHUNK = 1 << 16  # HDF5 chunk length for written datasets
_UINT32_MAX = (1 << 32) - 1


def _compression() -> dict:
    """Blosc/LZ4 with byte shuffle, as the DSEC files themselves; readable wherever hdf5plugin is."""
    return dict(hdf5plugin.Blosc(cname="lz4", clevel=5, shuffle=hdf5plugin.Blosc.SHUFFLE))


class DsecReader(EventSource):
    """An open DSEC-layout file: `read(t0_us, t1_us)` loads only the events in [t0, t1).

    Validation on open (pass validate=False to skip the full scan of a trusted file): required
    datasets, equal lengths, non-decreasing time, polarity in {0, 1}, coordinates inside the sensor,
    and an `ms_to_idx` consistent with `events/t`. The scan runs block by block, so memory stays
    bounded. Sensor size: `width`/`height` attributes if present, else 640×480 (DSEC) if the
    coordinates fit, else max+1.
    """

    def __init__(self, path: str | os.PathLike, validate: bool = True):
        self.path = os.fspath(path)
        try:
            self._file = h5py.File(self.path, "r")
        except H5_ERRORS as exc:
            raise EvaedgeError(f"{self.path}: cannot open as HDF5, truncated or corrupt ({exc})") from None
        try:
            self._open(validate)
        except EvaedgeError:
            self.close()
            raise
        except H5_ERRORS as exc:
            self.close()
            raise EvaedgeError(f"{self.path}: cannot read events, truncated or corrupt ({exc})") from None

    # -- opening -------------------------------------------------------------------------------

    def _open(self, validate: bool) -> None:
        f = self._file
        missing = [f"events/{k}" for k in _FIELDS if f"events/{k}" not in f]
        if missing:
            raise EvaedgeError(f"{self.path}: not a DSEC event file (missing {', '.join(missing)})")
        self._d = {k: self._dataset(f"events/{k}") for k in _FIELDS}
        lengths = {k: d.shape[0] if d.ndim == 1 else None for k, d in self._d.items()}
        if None in lengths.values() or len(set(lengths.values())) != 1:
            shown = ", ".join(f"{k}={d.shape}" for k, d in self._d.items())
            raise EvaedgeError(f"{self.path}: events datasets have unequal lengths ({shown})")
        self.num_events = lengths["t"]
        self._check_dtypes()
        self.t_offset_us = self._t_offset()
        self._set_time_range()
        self._ms = self._ms_table()
        self._check_ms_table()
        # without the scan the sizes come from the attributes (coordinates and time order are
        # checked on read)
        self._scanned = validate
        max_x, max_y = self._scan() if validate else (-1, -1)
        self._set_size(max_x, max_y)

    def _dataset(self, name: str) -> h5py.Dataset:
        node = self._file[name]
        if not isinstance(node, h5py.Dataset):
            raise EvaedgeError(f"{self.path}: {name} is a {type(node).__name__}, expected a dataset")
        return node

    def _t_offset(self) -> int:
        """The scalar integer `t_offset` (0 when absent), bounded so that times stay exact."""
        if "t_offset" not in self._file:
            return 0
        d = self._dataset("t_offset")
        if d.shape not in ((), (1,)) or d.dtype.kind not in "iu":
            raise EvaedgeError(f"{self.path}: t_offset is {d.dtype} of shape {d.shape}, expected "
                               f"one integer (µs)")
        return check_time_offset(self.path, int(d[()].reshape(-1)[0] if d.shape else d[()]),
                                 "t_offset")

    def _ms_table(self) -> np.ndarray | None:
        """ms_to_idx, if present; its length is bounded by the recording's span before loading."""
        if "ms_to_idx" not in self._file:
            return None
        d = self._dataset("ms_to_idx")
        span_ms = (self._t_last - self._t_first) // 1000 if self.num_events else 0
        limit = max(self._t_last, 0) // 1000 + 2 + 1000 if self.num_events else 1002
        if d.ndim != 1 or d.dtype.kind not in "iu" or d.shape[0] > limit:
            raise EvaedgeError(f"{self.path}: ms_to_idx ({d.dtype}, shape {d.shape}) is not a 1-D "
                               f"integer index of a recording spanning {span_ms} ms")
        return d[()].astype(np.int64)

    def _check_dtypes(self) -> None:
        for name, dset in self._d.items():
            if not np.issubdtype(dset.dtype, np.integer):
                raise EvaedgeError(f"{self.path}: events/{name} has dtype {dset.dtype}, "
                                   f"expected integers")

    def _set_size(self, max_x: int, max_y: int) -> None:
        attrs = self._file.attrs
        if "width" in attrs and "height" in attrs:
            self.width, self.height = check_sensor_size(
                self.path, _int_attr(self.path, attrs, "width"), _int_attr(self.path, attrs, "height"),
                "width / height attributes")
        elif max_x < DSEC_WIDTH and max_y < DSEC_HEIGHT:
            self.width, self.height = DSEC_WIDTH, DSEC_HEIGHT
        else:
            self.width, self.height = check_sensor_size(self.path, max_x + 1, max_y + 1,
                                                        "event coordinates")
        if max_x >= self.width or max_y >= self.height:
            raise EvaedgeError(f"{self.path}: event coordinates beyond the {self.width}x{self.height} "
                               f"sensor (max x={max_x}, max y={max_y})")

    def _set_time_range(self) -> None:
        if self.num_events == 0:
            self.t_start_us = self.t_end_us = self.t_offset_us
            return
        t = self._d["t"]
        self._t_first = int(t[0])
        self._t_last = int(t[self.num_events - 1])
        ends = ((0, self._t_first), (self.num_events - 1, self._t_last))
        for i, t_rel in ends:  # Python ints: a uint64 time cannot wrap here
            check_event_times(self.path, np.array([t_rel + self.t_offset_us], object),
                              "events/t + t_offset", first=i)
        self.t_start_us = self._t_first + self.t_offset_us
        self.t_end_us = self._t_last + self.t_offset_us + 1

    def _scan(self) -> tuple[int, int]:
        """One pass over the file in blocks: time order, polarity, ms_to_idx; returns max x, max y."""
        max_x = max_y = -1
        prev_t = None
        for start in range(0, self.num_events, _SCAN_BLOCK):
            stop = min(start + _SCAN_BLOCK, self.num_events)
            t = self._d["t"][start:stop].astype(np.int64)
            check_time_order(self.path, t, prev_t, start)
            self._check_ms_block(t, start, prev_t)
            prev_t = int(t[-1])
            self._check_coords(start, stop)
            max_x = max(max_x, int(self._d["x"][start:stop].max()))
            max_y = max(max_y, int(self._d["y"][start:stop].max()))
        return max_x, max_y

    def _check_coords(self, start: int, stop: int) -> None:
        for name in ("x", "y"):
            if np.issubdtype(self._d[name].dtype, np.signedinteger) and \
                    int(self._d[name][start:stop].min()) < 0:
                raise EvaedgeError(f"{self.path}: negative event coordinate in events/{name}")
        p = self._d["p"][start:stop]
        if int(p.max()) > 1 or int(p.min()) < 0:
            raise EvaedgeError(f"{self.path}: polarity outside {{0, 1}} in events/p")

    def _check_ms_block(self, t: np.ndarray, start: int, prev_t: int | None) -> None:
        """Every ms_to_idx entry pointing into this block must be the first event of its ms."""
        if self._ms is None:
            return
        k0, k1 = np.searchsorted(self._ms, [start, start + t.size], side="left")
        if k0 == k1:
            return
        inside = np.arange(k0, k1)
        local = self._ms[inside] - start
        ms_us = inside * 1000
        before = np.where(local > 0, t[np.maximum(local - 1, 0)],
                          prev_t if prev_t is not None else np.iinfo(np.int64).min)
        if np.any(t[local] < ms_us) or np.any(before >= ms_us):
            k = int(inside[np.flatnonzero((t[local] < ms_us) | (before >= ms_us))[0]])
            raise EvaedgeError(f"{self.path}: ms_to_idx[{k}] does not match events/t")

    def _check_ms_table(self) -> None:
        ms = self._ms
        if ms is None:
            return
        if ms.ndim != 1:
            raise EvaedgeError(f"{self.path}: ms_to_idx is not 1-D")
        if ms.size and (np.any(np.diff(ms) < 0) or ms[0] < 0 or ms[-1] > self.num_events):
            raise EvaedgeError(f"{self.path}: ms_to_idx is not a valid index into the events")
        # entries equal to num_events claim that no event is at or after that millisecond
        at_end = np.flatnonzero(ms == self.num_events)
        if at_end.size and self.num_events and int(self._d["t"][self.num_events - 1]) >= at_end[0] * 1000:
            raise EvaedgeError(f"{self.path}: ms_to_idx[{int(at_end[0])}] does not match events/t")

    # -- reading -------------------------------------------------------------------------------

    def index_of(self, t_rel_us: int) -> int:
        """Index of the first event with relative time >= t_rel_us."""
        n = self.num_events
        if n == 0 or t_rel_us <= self._t_first:
            return 0
        if t_rel_us > self._t_last:
            return n
        lo, hi = 0, n
        if self._ms is not None and t_rel_us >= 0:
            k = t_rel_us // 1000
            if k < self._ms.size:
                lo = int(self._ms[k])
                hi = int(self._ms[k + 1]) if k + 1 < self._ms.size else n
            else:
                lo = int(self._ms[-1]) if self._ms.size else 0
        return self._bisect(t_rel_us, lo, hi)

    def _bisect(self, r: int, lo: int, hi: int) -> int:
        """First index in [lo, hi] with t >= r, reading single elements until the span is small."""
        t = self._d["t"]
        while hi - lo > _BISECT_SPAN:
            mid = (lo + hi) // 2
            if int(t[mid]) < r:
                lo = mid + 1
            else:
                hi = mid
        block = t[lo:hi].astype(np.int64)
        return lo + int(np.searchsorted(block, r, side="left"))

    def next_time_us(self, t_us: int) -> int | None:
        """Time of the first event at or after t_us (absolute µs), None if there is none."""
        i = self.index_of(int(t_us) - self.t_offset_us)
        return None if i >= self.num_events else int(self._d["t"][i]) + self.t_offset_us

    def read(self, t0_us: int, t1_us: int) -> EventArray:
        """Events with t0 <= t < t1 (absolute µs)."""
        try:
            lo = self.index_of(int(t0_us) - self.t_offset_us)
            hi = max(lo, self.index_of(int(t1_us) - self.t_offset_us))
            return self.read_range(lo, hi)
        except H5_ERRORS as exc:
            raise EvaedgeError(f"{self.path}: cannot read events, truncated or corrupt ({exc})") from None

    def read_range(self, lo: int, hi: int) -> EventArray:
        """Events with index lo <= i < hi."""
        d = self._d
        x, y = d["x"][lo:hi].astype(np.uint16, copy=False), d["y"][lo:hi].astype(np.uint16, copy=False)
        if x.size and (int(x.max()) >= self.width or int(y.max()) >= self.height):
            raise EvaedgeError(f"{self.path}: event coordinates beyond the "
                               f"{self.width}x{self.height} sensor")
        t_us = d["t"][lo:hi].astype(np.int64) + self.t_offset_us
        if not self._scanned:
            check_time_order(self.path, t_us, None, lo)
        p = d["p"][lo:hi].astype(np.uint8, copy=False)
        return EventArray(x, y, t_us, p, self.width, self.height)

    def close(self) -> None:
        f = getattr(self, "_file", None)
        if f is not None:
            f.close()
            self._file = None


def _int_attr(path: str, attrs, name: str) -> int:
    value = attrs[name]
    if isinstance(value, np.ndarray) and value.size == 1:
        value = value.reshape(-1)[0]
    if not isinstance(value, (int, np.integer)):
        raise EvaedgeError(f"{path}: attribute {name} = {value!r} is not an integer")
    return int(value)


class DsecWriter:
    """Streams events into a DSEC-layout file under a temporary name; `close()` renames it.

    `append(events)` takes time-ordered chunks (each later than the last) and extends `ms_to_idx`
    as it goes. `t_offset_us=None` takes the first event's time. As a context manager, an exception
    leaves nothing at `path`.
    """

    def __init__(self, path: str | os.PathLike, width: int, height: int,
                 t_offset_us: int | None = None):
        self.path = os.fspath(path)
        self.width, self.height = int(width), int(height)
        self.t_offset_us = None if t_offset_us is None else int(t_offset_us)
        self._output = AtomicOutput(self.path)
        with contextlib.ExitStack() as undo:  # a failure while setting up leaves nothing behind
            undo.callback(self._output.discard)
            self._file = h5py.File(self._output.open_latched(), "w")
            undo.callback(self._file.close)
            self._create_datasets()
            undo.pop_all()
        self.count = 0
        self._last_rel = None  # relative time of the last event written
        self._ms_next = 0  # next millisecond whose ms_to_idx entry is still unknown

    def _create_datasets(self) -> None:
        self._file.attrs["width"] = self.width
        self._file.attrs["height"] = self.height
        group = self._file.create_group("events")
        dtypes = dict(x=np.uint16, y=np.uint16, p=np.uint8, t=np.uint32)
        self._d = {k: group.create_dataset(k, (0,), dtypes[k], maxshape=(None,), chunks=(_CHUNK,),
                                           **_compression()) for k in _FIELDS}
        self._ms = self._file.create_dataset("ms_to_idx", (0,), np.uint64, maxshape=(None,),
                                             chunks=(_CHUNK,), **_compression())

    def append(self, events: EventArray) -> None:
        if len(events) == 0:
            return
        if self.t_offset_us is None:
            self.t_offset_us = int(events.t_us[0])
        rel = np.asarray(events.t_us, np.int64) - self.t_offset_us
        self._check(events, rel)
        n, k = self.count, len(events)
        values = dict(x=events.x, y=events.y, p=events.p, t=rel)
        with self._output.faults():
            for name, dset in self._d.items():
                dset.resize(n + k, axis=0)
                dset[n:] = np.asarray(values[name]).astype(dset.dtype)
            self._extend_ms(rel, n)
        self.count = n + k
        self._last_rel = int(rel[-1])

    def _extend_ms(self, rel: np.ndarray, n: int) -> None:
        """Entries for every millisecond whose first event lies in this chunk."""
        ms_last = int(rel[-1]) // 1000
        if ms_last < self._ms_next:
            return
        ms_us = np.arange(self._ms_next, ms_last + 1, dtype=np.int64) * 1000
        idx = n + np.searchsorted(rel, ms_us, side="left")
        start = self._ms.shape[0]
        self._ms.resize(start + idx.size, axis=0)
        self._ms[start:] = idx.astype(np.uint64)
        self._ms_next = ms_last + 1

    def _check(self, events: EventArray, rel: np.ndarray) -> None:
        x, y = np.asarray(events.x), np.asarray(events.y)
        if not (np.issubdtype(x.dtype, np.integer) and np.issubdtype(y.dtype, np.integer)):
            raise EvaedgeError(f"{self.path}: DSEC layout stores integer pixel coordinates, "
                               f"got {x.dtype}")
        if int(x.min()) < 0 or int(y.min()) < 0 or int(x.max()) >= self.width \
                or int(y.max()) >= self.height:
            raise EvaedgeError(f"{self.path}: event coordinates beyond the "
                               f"{self.width}x{self.height} sensor")
        if first_decrease(rel, self._last_rel) is not None:
            raise EvaedgeError(f"{self.path}: events are not in time order")
        if rel[0] < 0 or rel[-1] > _UINT32_MAX:
            raise EvaedgeError(f"{self.path}: event time {int(rel[0] if rel[0] < 0 else rel[-1])} µs "
                               f"relative to t_offset does not fit the uint32 of the DSEC layout")
        p = np.asarray(events.p)
        if int(p.min()) < 0 or int(p.max()) > 1:
            raise EvaedgeError(f"{self.path}: polarity outside {{0, 1}}")

    def close(self, ok: bool = True) -> None:
        """ok: finish the file and rename it into place; else remove the temporary file."""
        if self._file is None:
            return
        try:
            with self._output.committing(ok), self._file:
                if ok:
                    self._finish()
        finally:
            self._file = None

    def _finish(self) -> None:
        """Terminal ms_to_idx entry (= number of events) and the scalar t_offset."""
        start = self._ms.shape[0]
        self._ms.resize(start + 1, axis=0)
        self._ms[start] = self.count
        self._file.create_dataset("t_offset", data=np.int64(self.t_offset_us or 0))

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close(ok=exc_type is None)


def write_dsec(path: str | os.PathLike, events: EventArray, t_offset_us: int | None = None) -> None:
    """Write a whole EventArray as a DSEC-layout file (atomically)."""
    with DsecWriter(path, events.width, events.height, t_offset_us) as writer:
        for start in range(0, len(events), _SCAN_BLOCK):
            writer.append(events[start:start + _SCAN_BLOCK])
