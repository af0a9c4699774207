"""The native decoders (runtime/src/decode.c through evaedge.native.decoders) against the numpy
ones they replace: the same events, dtypes and carried state, block by block, on the real samples,
on synthetic streams and on random words; whole-file reads (read_events: one decode into columns
allocated once) against the block-cached path; and read_events' peak memory against its output."""

from __future__ import annotations

import tracemalloc
from dataclasses import astuple

import numpy as np
import pytest

from evaedge.events import open_events, read_events
from evaedge.events.aedat4 import Aedat4Reader
from evaedge.events.dat import _RECORD, DatReader, DatState, decode_dat, decode_dat_numpy, write_dat
from evaedge.events.evt2 import Evt2State, decode_evt2, decode_evt2_numpy, encode_evt2
from evaedge.events.evt3 import Evt3State, decode_evt3, decode_evt3_numpy, evt3_bound
from evaedge.events.evt3_encoder import encode_evt3
from evaedge.events.raw import RawReader, write_raw
from evaedge.native import decoders
from fixtures.real_data import _get as real_path
from fuzz.seeds import aedat4_bytes, random_events

pytestmark = pytest.mark.skipif(not decoders.available(), reason="no native library (pip install . "
                                "builds it; EVAEDGE_NATIVE=off switches it off)")


def assert_same(native, numpy_):
    (a, state_a), (b, state_b) = native, numpy_
    for column in ("x", "y", "t_us", "p"):
        ca, cb = getattr(a, column), getattr(b, column)
        assert ca.dtype == cb.dtype, column
        np.testing.assert_array_equal(ca, cb, err_msg=column)
    assert astuple(state_a) == astuple(state_b)


def in_blocks(native, numpy_, words, state, pieces: int = 7):
    """Both decoders over the same pieces, each carrying its own state; the events of all pieces."""
    state_a = state_b = state
    for piece in np.array_split(words, pieces):
        a, b = native(piece, state_a), numpy_(piece, state_b)
        assert_same(a, b)
        state_a, state_b = a[1], b[1]
    return state_a


@pytest.fixture(scope="module")
def real_evt2():
    return read_events(real_path("evt2"))


def _words(seed: int, n: int, dtype) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.integers(0, np.iinfo(dtype).max, n, dtype=np.uint64, endpoint=True).astype(dtype)


def test_evt3_matches_numpy(real_evt2):
    ev = real_evt2
    real = encode_evt3(ev.t_us, ev.x, ev.y, ev.p)  # real structure: the encoder emits vectors
    edges = encode_evt3(*_dense_edges())
    for words in (real, edges, _words(0, 300_000, np.uint16)):
        state = in_blocks(decode_evt3, decode_evt3_numpy, words, Evt3State())
        assert evt3_bound(words) >= len(decode_evt3(words, Evt3State())[0])
    assert state.dropped > 0  # random words: events before the first time / row / base


def test_evt2_matches_numpy(real_evt2):
    ev = real_evt2
    for words in (encode_evt2(ev.t_us, ev.x, ev.y, ev.p, keepalive_every=50),
                  _words(1, 300_000, np.uint32)):
        state = in_blocks(decode_evt2, decode_evt2_numpy, words, Evt2State())
    assert state.wraps > 0 and state.dropped >= 0


@pytest.mark.parametrize("version", [1, 2])
def test_dat_matches_numpy(version):
    rng = np.random.default_rng(version)
    records = np.zeros(200_000, _RECORD)
    records["t"] = np.sort(rng.integers(0, 1 << 32, records.size, dtype=np.uint64))  # with roll-overs
    records["t"][150_000:] = rng.integers(0, 1 << 32, 50_000, dtype=np.uint64)  # and garbage
    records["data"] = rng.integers(0, 1 << 32, records.size, dtype=np.uint64)
    state = in_blocks(lambda r, s: decode_dat(r, version, s), lambda r, s: decode_dat_numpy(r, version, s),
                      records, DatState())
    assert state.offset > 0


def _dense_edges():
    """Runs of neighbouring pixels firing in the same µs (what EVT 3 vectors encode)."""
    rng = np.random.default_rng(5)
    runs = 20_000
    length = rng.integers(3, 14, runs)
    idx = np.repeat(np.arange(runs), length)
    x = rng.integers(0, 1200, runs)[idx] + np.arange(idx.size) - np.repeat(np.cumsum(length) - length, length)
    t = np.sort(rng.integers(0, 40_000, runs))[idx]
    return t.astype(np.int64), x.astype(np.uint16), rng.integers(0, 720, runs)[idx].astype(np.uint16), \
        rng.integers(0, 2, runs)[idx].astype(np.uint8)


@pytest.mark.parametrize("compression", [1, 3])
def test_aedat4_matches_numpy(tmp_path, monkeypatch, compression):
    """Real sample (LZ4) and a hand-written file (LZ4 / zstd): the native per-event decode gives
    the numpy decode's events; whole-file and block-cached reads agree."""
    path = tmp_path / "a.aedat4"
    path.write_bytes(aedat4_bytes(random_events(5000, (64, 48), seed=3), compression, 700))
    paths = [path] + ([real_path("aedat4")] if compression == 1 else [])
    for p in paths:
        native = Aedat4Reader(p).read_all()
        whole = read_events(p)
        monkeypatch.setattr(decoders, "available", lambda: False)
        reference = Aedat4Reader(p).read_all()
        monkeypatch.undo()
        for ev in (native, whole):
            for column in ("x", "y", "t_us", "p"):
                np.testing.assert_array_equal(getattr(ev, column), getattr(reference, column))


def test_whole_file_reads_match_block_reads(tmp_path, real_evt2):
    """keep_all (one decode into columns of every event) gives what the block cache gives, for
    the whole file and for time slices, with many small blocks."""
    ev = real_evt2
    raw3, raw2, dat = tmp_path / "a3.raw", tmp_path / "a2.raw", tmp_path / "a.dat"
    write_raw(raw3, ev, "3.0")
    write_raw(raw2, ev, "2.0")
    write_dat(dat, ev)
    cases = [(RawReader, raw3), (RawReader, raw2), (DatReader, dat)]
    for cls, path in cases:
        blocks, whole = cls(path, block_bytes=1 << 16), cls(path, block_bytes=1 << 16, keep_all=True)
        assert len(whole._blocks) > 10 and whole.num_events == blocks.num_events == len(ev)
        t_mid = int(ev.t_us[len(ev) // 3])
        for t0, t1 in ((whole.t_start_us, whole.t_end_us), (t_mid, t_mid + 7000)):
            a, b = whole.read(t0, t1), blocks.read(t0, t1)
            for column in ("x", "y", "t_us", "p"):
                np.testing.assert_array_equal(getattr(a, column), getattr(b, column))
        np.testing.assert_array_equal(whole.read_all().x, ev.x)  # (EVT 3 keeps time mod 2^24 µs)


def test_read_events_memory_is_its_output(tmp_path):
    """Peak traced memory of read_events <= 1.2x the arrays it returns (one decode into columns
    allocated once; the block cache would hold a second copy)."""
    ev = random_events(6_000_000, (640, 480), seed=7, duration_us=4_000_000)
    path = tmp_path / "big.raw"
    write_raw(path, ev, "3.0")
    del ev
    tracemalloc.start()
    try:
        out = read_events(path)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    size = sum(getattr(out, c).nbytes for c in ("x", "y", "t_us", "p"))
    assert len(out) == 6_000_000
    assert peak <= 1.2 * size, (peak, size)
    with open_events(path) as source:  # the bounded-memory path reads the same events
        np.testing.assert_array_equal(source.read_all().t_us, out.t_us)


def test_whole_file_read_decodes_each_block_once(tmp_path, monkeypatch, real_evt2):
    """No cliff: past the block cache's size the cached path decodes evicted blocks again on
    read_all; the whole-file path (read_events) never decodes a block twice."""
    import evaedge.events.scan as scan

    path = tmp_path / "a.raw"
    write_raw(path, real_evt2, "2.0")
    monkeypatch.setattr(scan, "CACHE_BYTES", 1 << 16)  # a tiny cache: every block is evicted
    decoded = []
    original = RawReader._decode
    monkeypatch.setattr(RawReader, "_decode", lambda self, h: decoded.append(h) or original(self, h))
    for keep_all in (False, True):
        decoded.clear()
        with RawReader(path, block_bytes=1 << 16, keep_all=keep_all) as source:
            ev = source.read_all()
            blocks = len(source._blocks)
        assert len(ev) == len(real_evt2) and blocks > 10
        assert len(decoded) == (0 if keep_all else blocks)
