"""Times that cannot be right are refused on open, naming the first offending event: time going
backwards, times outside ±2^62 µs (evaedge.events.limits), and a count that the read would not
give (issue 33: a bindump whose last record is t = -2^63 opened with 2,009 events and read none)."""

import h5py
import numpy as np
import pytest

from evaedge.errors import EvaedgeError
from evaedge.events import open_events
from evaedge.events.bindump import HEADER, RECORD, write_bindump
from evaedge.events.dsec import write_dsec
from evaedge.events.limits import check_time_order, first_decrease
from fuzz.seeds import random_events

INT64_MIN = np.iinfo(np.int64).min


def _bindump_with_time(path, n, at, t_us):
    write_bindump(path, random_events(n, (64, 48), seed=1))
    data = bytearray(path.read_bytes())
    offset = HEADER.size + RECORD.itemsize * at
    data[offset:offset + 8] = int(t_us).to_bytes(8, "little", signed=True)
    path.write_bytes(bytes(data))


def _refused_on_open(path, *parts):
    with pytest.raises(EvaedgeError) as info:
        open_events(path)
    message = str(info.value)
    assert message.startswith(f"{path}: "), message
    for part in parts:
        assert part in message, message


def test_bindump_ending_in_int64_min_is_refused_with_its_record(tmp_path):
    path = tmp_path / "end.bin"
    _bindump_with_time(path, 2009, 2008, INT64_MIN)
    _refused_on_open(path, f"event time {INT64_MIN} µs is out of range", "event 2008")


def test_bindump_time_going_back_names_the_event(tmp_path):
    path = tmp_path / "back.bin"
    _bindump_with_time(path, 500, 300, 5)
    _refused_on_open(path, "event time decreases at event 300", "-> 5 µs")


def test_bindump_time_just_beyond_the_bound(tmp_path):
    path = tmp_path / "far.bin"
    _bindump_with_time(path, 50, 0, -(1 << 62) - 1)
    _refused_on_open(path, "out of range", "event 0")


def test_dsec_int64_min_inside_the_events_is_refused(tmp_path):
    path = tmp_path / "e.h5"
    write_dsec(path, random_events(400, (64, 48), seed=2), t_offset_us=0)
    with h5py.File(path, "r+") as f:
        t = f["events/t"][()].astype(np.int64)
        t[200] = INT64_MIN
        del f["events/t"]
        f["events/t"] = t
    _refused_on_open(path, "event time decreases at event 200")


def test_first_decrease_does_not_trust_wrapping_differences():
    t = np.array([1 << 62, INT64_MIN], np.int64)  # np.diff wraps to a positive step
    assert int(np.diff(t)[0]) > 0
    assert first_decrease(t) == 1
    assert first_decrease(np.array([3, 4], np.int64), before=5) == 0
    assert first_decrease(np.array([3, 3, 4], np.int64), before=3) is None
    with pytest.raises(EvaedgeError, match="f: event time decreases at event 11 "):
        check_time_order("f", np.array([0, 7, 6], np.int64), None, first=9)


def test_dsec_unscanned_reads_check_time_in_the_chunks(tmp_path):
    from evaedge.events.dsec import DsecReader

    path = tmp_path / "e.h5"
    write_dsec(path, random_events(400, (64, 48), seed=2), t_offset_us=0)
    with h5py.File(path, "r+") as f:
        t = f["events/t"][()]
        t[300] = t[299] - 1
        f["events/t"][...] = t
    _refused_on_open(path, "event time decreases at event 300")
    with DsecReader(path, validate=False) as src:  # a trusted file: no scan on open
        assert len(src.read_range(0, 300)) == 300
        with pytest.raises(EvaedgeError, match=r"e.h5: event time decreases at event 300 "):
            src.read_range(200, 400)
