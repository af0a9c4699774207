"""DSEC layout: round trip, ms_to_idx, chunked reads by time, and clear errors on bad files."""

from __future__ import annotations

import h5py
import hdf5plugin
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from evaedge.errors import EvaedgeError
from evaedge.events import open_events, read_events
from evaedge.events import dsec as dsec_mod
from evaedge.events.array import EventArray
from evaedge.events.dsec import DsecReader, DsecWriter, write_dsec
from fixtures.events import make_random_events


def _same(a: EventArray, b: EventArray) -> None:
    for name in ("x", "y", "t_us", "p"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def test_round_trip_dtypes_and_attrs(dsec_file):
    ev = dsec_file.events
    with h5py.File(dsec_file.path, "r") as f:
        assert [f[f"events/{k}"].dtype for k in "xypt"] == [np.uint16, np.uint16, np.uint8, np.uint32]
        assert f["ms_to_idx"].dtype == np.uint64 and f["t_offset"].dtype == np.int64
        assert int(f["t_offset"][()]) == ev.t_us[0] - 123
        assert (f.attrs["width"], f.attrs["height"]) == (64, 48)
    back = read_events(dsec_file.path)
    _same(back, ev)
    assert (back.width, back.height) == (64, 48)
    with open_events(dsec_file.path) as src:
        assert src.t_start_us == ev.t_us[0] and src.t_end_us == ev.t_us[-1] + 1
        assert src.num_events == len(ev)


def test_ms_to_idx_is_first_event_of_each_millisecond(dsec_file):
    with h5py.File(dsec_file.path, "r") as f:
        t, ms = f["events/t"][()].astype(np.int64), f["ms_to_idx"][()].astype(np.int64)
    expected = np.searchsorted(t, np.arange(ms.size) * 1000, side="left")
    np.testing.assert_array_equal(ms, expected)
    assert ms[-1] == t.size and (ms.size - 2) * 1000 <= t[-1] < (ms.size - 1) * 1000


def test_streaming_writer_matches_whole_writer(tmp_path, random_events):
    ev = random_events(3_000, seed=4)
    write_dsec(tmp_path / "a.h5", ev)
    cuts = [0, 1, 1, 700, 701, 2500, len(ev)]
    with DsecWriter(tmp_path / "b.h5", ev.width, ev.height) as w:
        for lo, hi in zip(cuts[:-1], cuts[1:]):
            w.append(ev[lo:hi])
    with h5py.File(tmp_path / "a.h5") as a, h5py.File(tmp_path / "b.h5") as b:
        for key in ("events/x", "events/y", "events/p", "events/t", "ms_to_idx", "t_offset"):
            np.testing.assert_array_equal(a[key][()], b[key][()], err_msg=key)


def test_writer_failure_leaves_nothing(tmp_path, random_events):
    ev = random_events(100)
    with pytest.raises(EvaedgeError, match="time order"):
        with DsecWriter(tmp_path / "out.h5", ev.width, ev.height) as w:
            w.append(ev[50:])
            w.append(ev[:50])
    assert list(tmp_path.iterdir()) == []


def test_writer_rejects_time_overflow_and_off_sensor(tmp_path, random_events):
    ev = random_events(10)
    ev.t_us[-1] = ev.t_us[0] + (1 << 32)
    with pytest.raises(EvaedgeError, match="uint32"):
        write_dsec(tmp_path / "o.h5", ev)
    ev = random_events(10)
    with pytest.raises(EvaedgeError, match="beyond"):
        write_dsec(tmp_path / "o.h5", EventArray(ev.x, ev.y, ev.t_us, ev.p, 8, 8))


@settings(max_examples=40, deadline=None)
@given(a=st.integers(-20_000, 130_000), span=st.integers(0, 60_000))
def test_read_returns_exactly_the_events_in_range(a, span, tmp_path_factory):
    path, ev = _shared_file(tmp_path_factory)
    t0 = int(ev.t_us[0]) + a
    with DsecReader(path) as src:
        _same(src.read(t0, t0 + span), ev.time_slice(t0, t0 + span))


_CACHE: dict = {}


def _shared_file(tmp_path_factory):
    """One file (dense bursts on equal timestamps, an empty gap) for all hypothesis examples."""
    if "f" not in _CACHE:
        ev = make_random_events(20_000, seed=2, duration_us=100_000)
        ev.t_us[5000:9000] = ev.t_us[5000]  # a burst: thousands of events on one µs
        keep = (ev.t_us < ev.t_us[0] + 40_000) | (ev.t_us > ev.t_us[0] + 47_500)  # a quiet gap
        ev = ev[keep]
        path = tmp_path_factory.mktemp("dsec") / "e.h5"
        write_dsec(path, ev, t_offset_us=0)
        _CACHE["f"] = (path, ev)
    return _CACHE["f"]


def test_chunks_cover_everything_once(dsec_file):
    with open_events(dsec_file.path) as src:
        parts = list(src.chunks(7_000))
    _same(EventArray.concatenate(parts, 64, 48), dsec_file.events)


def test_read_without_ms_to_idx_and_by_bisection(tmp_path, random_events, monkeypatch):
    """Files lacking ms_to_idx still read correctly (binary search over events/t)."""
    ev = random_events(5_000, seed=3)
    path = tmp_path / "e.h5"
    write_dsec(path, ev)
    with h5py.File(path, "a") as f:
        del f["ms_to_idx"]
    monkeypatch.setattr(dsec_mod, "_BISECT_SPAN", 16)
    t0 = int(ev.t_us[0]) + 33_333
    with DsecReader(path) as src:
        _same(src.read(t0, t0 + 20_000), ev.time_slice(t0, t0 + 20_000))


def _raw_file(path, x, y, p, t, *, attrs=None, ms=None, t_offset=0, drop=()):
    """A DSEC-like file written by hand (Blosc, as real DSEC), possibly broken on purpose."""
    comp = hdf5plugin.Blosc(cname="lz4")
    with h5py.File(path, "w") as f:
        for k, v, dt in (("x", x, np.uint16), ("y", y, np.uint16), ("p", p, np.uint8),
                         ("t", t, np.uint32)):
            if k not in drop:
                f.create_dataset(f"events/{k}", data=np.asarray(v, dt), **comp)
        if ms is not None:
            f.create_dataset("ms_to_idx", data=np.asarray(ms, np.uint64))
        f.create_dataset("t_offset", data=np.int64(t_offset))
        f.attrs.update(attrs or {})
    return path


def _good_columns(n=100):
    t = np.arange(n) * 50
    return np.arange(n) % 64, np.arange(n) % 48, np.arange(n) % 2, t, \
        np.searchsorted(t, np.arange(t[-1] // 1000 + 2) * 1000)


def test_real_dsec_style_file_defaults_to_640x480(tmp_path):
    x, y, p, t, ms = _good_columns()
    path = _raw_file(tmp_path / "d.h5", x * 9, y * 9, p, t, ms=ms, t_offset=10**12)
    ev = read_events(path)
    assert (ev.width, ev.height) == (640, 480)
    np.testing.assert_array_equal(ev.t_us, t + 10**12)


@pytest.mark.parametrize("case, message", [
    ("missing", "missing events/p"),
    ("unequal", "unequal lengths"),
    ("decreasing", "time decreases at event 40"),
    ("off_sensor", "beyond the 64x48 sensor"),
    ("polarity", "polarity"),
    ("bad_ms", r"ms_to_idx\[2\] does not match"),
    ("float_x", "dtype float"),
])
def test_bad_files_raise_one_clear_error(tmp_path, case, message):
    x, y, p, t, ms = _good_columns()
    kwargs = dict(attrs={"width": 64, "height": 48}, ms=ms)
    if case == "missing":
        kwargs["drop"] = ("p",)
    elif case == "unequal":
        y = y[:-1]
    elif case == "decreasing":
        t = t.copy()
        t[40] = t[39] - 1
        kwargs["ms"] = None
    elif case == "off_sensor":
        x = x.copy()
        x[7] = 64
    elif case == "polarity":
        p = p.copy()
        p[3] = 2
    elif case == "bad_ms":
        kwargs["ms"] = ms.copy()
        kwargs["ms"][2] += 1
    path = _raw_file(tmp_path / "bad.h5", x, y, p, t, **kwargs)
    if case == "float_x":
        with h5py.File(path, "a") as f:
            del f["events/x"]
            f["events/x"] = np.asarray(x, np.float32)
    with pytest.raises(EvaedgeError, match=message) as info:
        open_events(path)
    assert str(path) in str(info.value)


def test_truncated_file_raises_clear_error(tmp_path, random_events):
    path = tmp_path / "t.h5"
    write_dsec(path, random_events(50_000, seed=5))
    data = path.read_bytes()
    for keep in (len(data) // 2, 4096):
        path.write_bytes(data[:keep])
        with pytest.raises(EvaedgeError, match="truncated or corrupt") as info:
            open_events(path)
        assert str(path) in str(info.value)


def test_not_hdf5_is_rejected(tmp_path):
    path = tmp_path / "junk.h5"
    path.write_bytes(b"not an event file at all")
    with pytest.raises(EvaedgeError, match="junk.h5"):
        open_events(path)
