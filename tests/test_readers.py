"""Readers: pinned real files, vectorised decoders against straightforward reference decoders,
format detection by content, chunked reading, and the bad-file cases (truncated, wrong magic,
misleading extension, time roll-over, events outside the declared sensor)."""

from __future__ import annotations

import hashlib
import shutil
import struct
import sys
import warnings

import numpy as np
import pytest

from evaedge.errors import EvaedgeError
from evaedge.events import open_events, read_events
from evaedge.events.array import EventArray
from evaedge.events.evt2 import Evt2State, decode_evt2
from evaedge.events.evt3 import Evt3State, decode_evt3
from evaedge.events.evt3_encoder import encode_evt3
from evaedge.events.registry import detect_format
from evaedge.events.scan import TruncatedFileWarning
from fixtures.real_data import REAL_FILES
from fuzz.seeds import aedat4_bytes

# ---------------------------------------------------------------------------------------------
# Reference decoders: one word at a time, the documented policies written the obvious way.


def ref_evt3(words):
    y = base = pol = last_h = high = t = None
    wraps, out = 0, []

    def emit(x, p):
        if t is not None and y is not None:
            out.append((t, x, y, p))

    for w in map(int, words):
        typ, v = w >> 12, w & 0xFFF
        if typ == 0x0:
            y = w & 0x7FF
        elif typ == 0x8:
            if last_h is not None and last_h - v > 2048:
                wraps += 1  # 2^24 µs roll-over
            last_h = v
            high = v + 4096 * wraps if high is None else max(high, v + 4096 * wraps)
            t = high << 12 if t is None else max(t, high << 12)
        elif typ == 0x6 and high is not None:
            t = ((high << 12) | v) if t is None else max(t, (high << 12) | v)
        elif typ == 0x2:
            emit(w & 0x7FF, (w >> 11) & 1)
        elif typ == 0x3:
            base, pol = w & 0x7FF, (w >> 11) & 1
        elif typ in (0x4, 0x5) and base is not None:
            nbits = 12 if typ == 0x4 else 8
            for b in range(nbits):
                if v >> b & 1:
                    emit(base + b, pol)
            base += nbits
    return out


def ref_evt2(words):
    last_h = high = None
    wraps, t, out = 0, -1, []
    for w in map(int, words):
        typ = w >> 28
        if typ == 0x8:
            h = w & 0xFFFFFFF
            if last_h is not None and last_h - h > 1 << 27:
                wraps += 1  # 2^34 µs roll-over
            last_h = h
            high = (h + (wraps << 28)) << 6
        elif typ in (0x0, 0x1, 0xA) and high is not None:
            t = max(t, high + ((w >> 22) & 0x3F))
            if typ <= 1:
                out.append((t, (w >> 11) & 0x7FF, w & 0x7FF, typ))
    return out


def as_tuples(dec):
    return list(zip(dec.t_us.tolist(), dec.x.tolist(), dec.y.tolist(), dec.p.tolist()))


def random_evt3_words(rng, n, vectors=0.22):
    """A stream of every word type, with TIME_HIGH keep-alives, small backward TIME_HIGH and
    TIME_LOW steps and 2^24 µs wraps, vectors before any base, empty vector masks, and ignored
    types. `vectors`: share of VECT_12 / VECT_8 words (sparse and dense decoding paths)."""
    p = np.array([.12, .42 - vectors, .08, vectors * .55, vectors * .45, .18, .12, .03, .03, .02])
    kinds = rng.choice([0x0, 0x2, 0x3, 0x4, 0x5, 0x6, 0x8, 0xA, 0xE, 0x7], p=p / p.sum(), size=n)
    words = np.zeros(n, np.uint16)
    high = int(rng.integers(3900, 4096))
    low = 0
    for i, k in enumerate(kinds):
        if k == 0x8:
            high = (high + int(rng.choice([0, 0, 1, 1, 2, -1]))) % 4096  # keep-alive, step, glitch
            payload = high
        elif k == 0x6:
            low = (low + int(rng.choice([0, 1, 5, 40, -3]))) % 4096  # sometimes steps back
            payload = low
        elif k in (0x0, 0x2, 0x3):
            payload = int(rng.integers(0, 64)) | (int(rng.integers(0, 2)) << 11)
        elif k in (0x4, 0x5) and rng.random() < 0.05:
            payload = 0  # an empty vector
        elif k in (0x4, 0x5) and rng.random() < 0.5:
            payload = 1 << int(rng.integers(0, 8))  # one event
        else:
            payload = int(rng.integers(0, 4096))
        words[i] = (k << 12) | payload
    return words


def random_evt2_words(rng, n):
    kinds = rng.choice([0x0, 0x1, 0x8, 0xA, 0xE], p=[.4, .35, .15, .05, .05], size=n)
    words = np.zeros(n, np.uint32)
    high = (1 << 28) - 40  # crosses the 2^34 µs wrap
    for i, k in enumerate(kinds):
        if k == 0x8:
            high = (high + int(rng.choice([0, 1, 1, 3, -1]))) % (1 << 28)
            words[i] = (0x8 << 28) | high
        else:
            words[i] = (int(k) << 28) | int(rng.integers(0, 1 << 28))
    return words


# ---------------------------------------------------------------------------------------------
# EVT 3.0


def W3(typ, v):
    return (typ << 12) | v


@pytest.mark.parametrize("words, expected", [
    # TIME_LOW steps back by 2 µs: the time stays (running maximum)
    ([W3(8, 1), W3(0, 5), W3(6, 100), W3(2, 3), W3(6, 98), W3(2, 4)],
     [(4196, 3, 5, 0), (4196, 4, 5, 0)]),
    # TIME_HIGH keep-alive (same value): no effect on the time
    ([W3(8, 1), W3(6, 100), W3(0, 7), W3(2, 1), W3(8, 1), W3(2, 2)],
     [(4196, 1, 7, 0), (4196, 2, 7, 0)]),
    # a new TIME_HIGH resets the low bits; TIME_LOW then adds to it
    ([W3(8, 1), W3(6, 4000), W3(0, 0), W3(2, 1), W3(8, 2), W3(2, 2), W3(6, 5), W3(2, 3)],
     [(8096, 1, 0, 0), (8192, 2, 0, 0), (8197, 3, 0, 0)]),
    # 2^24 µs wrap: TIME_HIGH 4095 -> 0 adds 2^24
    ([W3(8, 4095), W3(6, 4095), W3(0, 1), W3(2, 9), W3(8, 0), W3(6, 1), W3(2, 8)],
     [((1 << 24) - 1, 9, 1, 0), ((1 << 24) + 1, 8, 1, 0)]),
    # a TIME_HIGH one step back is a glitch: ignored, not a wrap
    ([W3(8, 10), W3(0, 1), W3(2, 1), W3(8, 9), W3(6, 5), W3(2, 2)],
     [(40960, 1, 1, 0), (40965, 2, 1, 0)]),
    # vectors: base, VECT_12 then VECT_8 continue at base + 12; polarity from VECT_BASE_X
    ([W3(8, 0), W3(0, 3), W3(3, (1 << 11) | 100), W3(4, 0b100000000101), W3(5, 0b10000001)],
     [(0, 100, 3, 1), (0, 102, 3, 1), (0, 111, 3, 1), (0, 112, 3, 1), (0, 119, 3, 1)]),
    # events before the first TIME_HIGH / ADDR_Y / VECT_BASE_X are dropped
    ([W3(0, 1), W3(2, 1), W3(8, 0), W3(4, 1), W3(2, 2), W3(3, 0), W3(5, 1)],
     [(0, 2, 1, 0), (0, 0, 1, 0)]),
])
def test_evt3_policies(words, expected):
    dec, _ = decode_evt3(np.array(words, np.uint16), Evt3State())
    assert as_tuples(dec) == expected
    assert ref_evt3(words) == expected


@pytest.mark.parametrize("seed, vectors", [(s, v) for s in range(4) for v in (0.02, 0.1, 0.3)])
def test_evt3_matches_reference_on_random_words(seed, vectors):
    rng = np.random.default_rng(seed)
    words = random_evt3_words(rng, 4000, vectors)
    dec, state = decode_evt3(words, Evt3State())
    assert as_tuples(dec) == ref_evt3(words)
    assert state.wraps >= 1  # the stream did cross 2^24 µs
    # any split into blocks, with the state carried, gives the same events
    cuts = np.sort(rng.choice(np.arange(1, words.size), 7, replace=False))
    state, parts = Evt3State(), []
    for block in np.split(words, cuts):
        d, state = decode_evt3(block, state)
        parts.append(as_tuples(d))
    assert sum(parts, []) == as_tuples(dec)


def ref_evt3_dropped(words):
    """How many events ref_evt3 leaves out: all before the first TIME_HIGH or ADDR_Y, and the
    vectors' before the first VECT_BASE_X."""
    seen, n = set(), 0
    for w in map(int, words):
        typ, v = w >> 12, w & 0xFFF
        if typ in (0x0, 0x3, 0x8):
            seen.add(typ)
        elif typ == 0x2:
            n += not {0x0, 0x8} <= seen
        elif typ in (0x4, 0x5):
            n += bin(v & (0xFFF if typ == 0x4 else 0xFF)).count("1") * (not {0x0, 0x3, 0x8} <= seen)
    return n


@pytest.mark.parametrize("bits_ratio", [-1, 1 << 40])  # vector events always / never unpacked
@pytest.mark.parametrize("ignored", [True, False])  # ignored word types present, or none
def test_evt3_decoding_paths_agree(monkeypatch, bits_ratio, ignored):
    """Each way the decoder lays out events (per word, or unpacked vector bits) and fills the
    row (position minus TIME_* count, or a repeat when ignored words sit in between) gives the
    reference's events and drop count, on random streams split anywhere."""
    import evaedge.events.evt3 as evt3
    monkeypatch.setattr(evt3, "_BITS_RATIO", bits_ratio)
    rng = np.random.default_rng(11)
    for vectors in (0.02, 0.3):
        lead = [W3(8, 0), W3(0, 5), W3(4, 0b1011), W3(2, 7), W3(5, 0xFF), W3(6, 9)]  # no base yet
        words = np.concatenate([np.array(lead, np.uint16), random_evt3_words(rng, 3000, vectors)])
        if not ignored:
            words = words[np.isin(words >> 12, [0x0, 0x2, 0x3, 0x4, 0x5, 0x6, 0x8])]
        whole, whole_state = decode_evt3(words, Evt3State())
        assert as_tuples(whole) == ref_evt3(words)
        assert whole_state.dropped == ref_evt3_dropped(words) > 0
        cuts = np.sort(rng.integers(0, words.size + 1, 9))  # anywhere, empty blocks too
        state, parts = Evt3State(), []
        for block in np.split(words, cuts):
            d, state = decode_evt3(block, state)
            parts += as_tuples(d)
        assert parts == as_tuples(whole) and state == whole_state


def test_evt3_encoder_round_trip(random_events):
    ev = random_events(20_000, (1280, 720), seed=3, t0_us=(1 << 24) - 30_000, duration_us=60_000)
    order = np.lexsort((ev.x, ev.p, ev.y, ev.t_us))
    ev = ev[order]
    for vectors in (True, False):
        words = encode_evt3(ev.t_us, ev.x, ev.y, ev.p, vectors=vectors)
        dec, _ = decode_evt3(words, Evt3State())
        assert np.array_equal(dec.t_us, ev.t_us) and np.array_equal(dec.x, ev.x)
        assert np.array_equal(dec.y, ev.y) and np.array_equal(dec.p, ev.p)


def test_evt3_encoder_uses_vectors():
    t = np.zeros(24, np.int64)
    x = np.arange(24) + 120
    words = encode_evt3(t, x, np.full(24, 3), np.ones(24, np.int64))
    assert set((words >> 12).tolist()) >= {0x3, 0x4}
    dec, _ = decode_evt3(words, Evt3State())
    assert dec.x.tolist() == x.tolist()


# ---------------------------------------------------------------------------------------------
# EVT 2.0


@pytest.mark.parametrize("seed", range(4))
def test_evt2_matches_reference_on_random_words(seed):
    rng = np.random.default_rng(seed)
    words = random_evt2_words(rng, 5000)
    dec, state = decode_evt2(words, Evt2State())
    assert as_tuples(dec) == ref_evt2(words)
    assert state.wraps == 1
    cuts = np.sort(rng.choice(np.arange(1, words.size), 5, replace=False))
    state, parts = Evt2State(), []
    for block in np.split(words, cuts):
        d, state = decode_evt2(block, state)
        parts.append(as_tuples(d))
    assert sum(parts, []) == as_tuples(dec)


def test_evt2_wrap_at_2_34_us(tmp_path):
    t = np.array([(1 << 34) - 100, (1 << 34) - 1, (1 << 34) + 5, (1 << 34) + 70], np.int64)
    ev = EventArray(np.array([1, 2, 3, 4], np.uint16), np.zeros(4, np.uint16), t,
                    np.array([0, 1, 0, 1], np.uint8), 640, 480)
    from evaedge.events.raw import write_raw
    write_raw(tmp_path / "w.raw", ev, evt="2.0")
    assert read_events(tmp_path / "w.raw").t_us.tolist() == t.tolist()


# ---------------------------------------------------------------------------------------------
# Real files, pinned


def _digests(ev):
    fields = dict(t=ev.t_us.astype("<u8"), x=ev.x.astype("<u2"), y=ev.y.astype("<u2"),
                  on=ev.p.astype(bool))
    return {k: hashlib.sha3_224(v.tobytes()).hexdigest() for k, v in fields.items()}


@pytest.mark.parametrize("name", sorted(REAL_FILES))
def test_real_file_pinned(name, real_file):
    path, pin = real_file(name), REAL_FILES[name]
    ev = read_events(path)
    assert len(ev) == pin.count
    assert (ev.width, ev.height) == pin.size
    assert tuple(int(v[0]) for v in (ev.t_us, ev.x, ev.y, ev.p)) == pin.first
    assert tuple(int(v[-1]) for v in (ev.t_us, ev.x, ev.y, ev.p)) == pin.last
    assert _digests(ev) == pin.digests
    assert ev.t_us.dtype == np.int64 and np.all(np.diff(ev.t_us) >= 0)


@pytest.mark.parametrize("name", sorted(REAL_FILES))
def test_real_file_chunks_equal_whole(name, real_file):
    whole = read_events(real_file(name))
    with open_events(real_file(name)) as src:
        parts = list(src.chunks(7_000))
        assert src.num_events == len(whole)
    joined = EventArray.concatenate(parts, whole.width, whole.height)
    assert np.array_equal(joined.t_us, whole.t_us) and np.array_equal(joined.x, whole.x)


def test_evt2_small_blocks_equal_whole(real_file):
    from evaedge.events.raw import RawReader
    whole = read_events(real_file("evt2"))
    with RawReader(real_file("evt2"), block_bytes=40_000) as src:
        assert len(src._blocks) > 40
        ev = src.read_all()
        mid = src.read(913_750_000, 913_760_000)
    assert np.array_equal(ev.t_us, whole.t_us) and np.array_equal(ev.y, whole.y)
    assert np.array_equal(mid.x, whole.time_slice(913_750_000, 913_760_000).x)


def test_dat_matches_struct_reader(real_file):
    """An independent reader: one struct.unpack per record, the DAT v2 field masks written out."""
    data = real_file("dat").read_bytes()
    start = data.index(b"\n% Date")
    start = data.index(b"\n", start + 1) + 1 + 2
    ref = []
    for off in range(start, len(data) - 7, 8):
        t, word = struct.unpack_from("<II", data, off)
        ref.append((t, word & 0x3FFF, (word >> 14) & 0x3FFF, int((word >> 28) != 0)))
    assert as_tuples(read_events(real_file("dat"))) == ref


@pytest.mark.parametrize("suffix", [".dat", ".aedat4", ".txt", ".h5"])
def test_misleading_extension_detected_by_content(real_file, tmp_path, suffix):
    fake = tmp_path / f"recording{suffix}"
    shutil.copy(real_file("evt2"), fake)
    assert detect_format(fake) == "raw"
    assert len(read_events(fake)) == REAL_FILES["evt2"].count


@pytest.mark.parametrize("name, suffix, kind", [("dat", ".raw", "dat"), ("aedat4", ".dat", "aedat4"),
                                               ("dat", ".aedat4", "dat")])
def test_other_formats_under_wrong_names(real_file, tmp_path, name, suffix, kind):
    fake = tmp_path / f"recording{suffix}"
    shutil.copy(real_file(name), fake)
    assert detect_format(fake) == kind
    assert len(read_events(fake)) == REAL_FILES[name].count


def test_aedat4_truncated_keeps_complete_packets(real_file, tmp_path):
    data = real_file("aedat4").read_bytes()
    cut = tmp_path / "cut.aedat4"
    cut.write_bytes(data[:len(data) // 2])
    with pytest.warns(TruncatedFileWarning) as record:
        ev = read_events(cut)
    assert any("ends inside a packet" in str(r.message) for r in record)
    whole = read_events(real_file("aedat4"))
    assert 0 < len(ev) < len(whole)
    assert np.array_equal(ev.t_us, whole.t_us[:len(ev)])


def test_aedat4_corrupt_packet(real_file, tmp_path):
    data = bytearray(real_file("aedat4").read_bytes())
    start = 18 + int.from_bytes(data[14:18], "little") + 8  # first packet's payload
    data[start:start + 64] = bytes(64)
    (tmp_path / "c.aedat4").write_bytes(bytes(data))
    with pytest.raises(EvaedgeError, match="cannot decompress the lz4 packet"):
        read_events(tmp_path / "c.aedat4")


def test_aedat4_without_lz4_says_what_to_install(real_file, monkeypatch):
    monkeypatch.setitem(sys.modules, "lz4", None)
    monkeypatch.setitem(sys.modules, "lz4.frame", None)
    with pytest.raises(EvaedgeError, match=r"'lz4' package, a dependency of evaedge missing here: pip install lz4"):
        read_events(real_file("aedat4"))


# ---------------------------------------------------------------------------------------------
# Synthetic files of every format


_aedat4_bytes = aedat4_bytes  # a minimal AEDAT 4.0 file written by hand (tests/fuzz/seeds.py)


@pytest.mark.parametrize("compression", [0, 1, 3])
def test_aedat4_synthetic_round_trip(random_events, tmp_path, compression):
    ev = random_events(2000, (346, 260), seed=5, t0_us=1_600_000_000_000_000)
    path = tmp_path / "s.aedat4"
    path.write_bytes(_aedat4_bytes(ev, compression))
    back = read_events(path)
    assert (back.width, back.height) == (346, 260)
    assert as_tuples(back) == as_tuples(ev)


def test_aedat4_event_outside_declared_size(random_events, tmp_path):
    ev = random_events(500, (346, 260), seed=2)
    ev.x[100] = 346
    path = tmp_path / "o.aedat4"
    path.write_bytes(_aedat4_bytes(ev, 0))
    with pytest.raises(EvaedgeError, match="outside the 346x260"):
        read_events(path)


def test_evt3_file_round_trip_and_geometry(random_events, tmp_path):
    from evaedge.events.raw import RawReader, write_raw
    ev = random_events(30_000, (1280, 720), seed=4)
    ev = ev[np.lexsort((ev.x, ev.p, ev.y, ev.t_us))]
    write_raw(tmp_path / "e.raw", ev, evt="3.0")
    with RawReader(tmp_path / "e.raw", block_bytes=4096) as src:
        assert src.version == "3.0" and (src.width, src.height) == (1280, 720)
        assert as_tuples(src.read_all()) == as_tuples(ev)
    write_raw(tmp_path / "g.raw", ev, evt="3.0", geometry=False, plugin_name="hal_plugin_gen41_evk3")
    assert read_events(tmp_path / "g.raw").width == 1280
    write_raw(tmp_path / "small.raw", ev, evt="3.0", geometry=False, plugin_name="hal_plugin_gen3_fx3")
    with pytest.raises(EvaedgeError, match="outside the 640x480 sensor declared by the plugin"):
        read_events(tmp_path / "small.raw")
    write_raw(tmp_path / "none.raw", ev, evt="3.0", geometry=False)
    src = open_events(tmp_path / "none.raw")
    assert (src.width, src.height) == (int(ev.x.max()) + 1, int(ev.y.max()) + 1)
    assert src.size_origin == "data"


def test_raw_truncated_word_recovers_with_warning(real_file, tmp_path):
    data = real_file("evt2").read_bytes()
    cut = tmp_path / "cut.raw"
    cut.write_bytes(data[:-2])
    with pytest.warns(TruncatedFileWarning, match="ends inside an EVT 2.0 word"):
        ev = read_events(cut)
    assert len(ev) == REAL_FILES["evt2"].count - 1


@pytest.mark.parametrize("content, match", [
    (b"% evt 2.1\n% end\n" + b"\0" * 8, "EVT 2.0, EVT 3.0"),
    (b"% Date 2020\n% plugin_name gen3\n", "no event data"),
    (b"% Date 2020\n% plugin_na", "truncated inside the '%' header"),
    (b"% Date 2020\n% plugin_name gen3\n" + b"\0" * 8, "neither an '% evt'"),
    (b"% Data file\n% Version 2\n\x05\x08" + b"\0" * 16, "event type 0x05"),
    (b"#!AER-DAT4.0\r\n\x10\x00\x00\x00abc", "truncated inside the AEDAT 4.0 header"),
    (b"#!AER-DAT2.0\r\n" + b"\0" * 32, "AEDAT 2.0 without an '# AEChip:' header line"),
    (b"#!AER-DAT3.0\r\n" + b"\0" * 32, "AEDAT 3.0 files are not supported"),
    (b"EVEDGEB1" + b"\0" * 30, "header announces"),
    (b"\x89HDF\r\n\x1a\n" + b"\0" * 100, "HDF5 file that cannot be opened"),
    (b"", "empty file"),
])
def test_bad_files_give_clear_errors(tmp_path, content, match):
    path = tmp_path / "bad.raw"
    path.write_bytes(content)
    with pytest.raises(EvaedgeError, match=match) as info:
        read_events(path)
    assert str(path) in str(info.value)


def test_unknown_content_names_the_expected_format(tmp_path):
    path = tmp_path / "x.aedat4"
    path.write_bytes(b"hello world, not events\n")
    with pytest.raises(EvaedgeError, match="named like an AEDAT 4.0 file"):
        read_events(path)


def test_dat_round_trip_and_roll_overs(tmp_path):
    from evaedge.events.dat import write_dat
    # uint32 writer: wraps at 2^32; a 31-bit driver: wraps at 2^31; a small step back is clamped
    for t in ([(1 << 32) - 10, (1 << 32) + 3, (1 << 32) + 4],
              [(1 << 31) - 10, (1 << 31) + 3, (1 << 31) + 4]):
        ev = EventArray(np.arange(3, dtype=np.uint16), np.ones(3, np.uint16), np.array(t, np.int64),
                        np.array([1, 0, 1], np.uint8), 304, 240)
        if t[0] < 1 << 31:  # a driver with a 31-bit counter writes t mod 2^31
            ev.t_us = ev.t_us % (1 << 31)
        write_dat(tmp_path / "d.dat", ev)
        back = read_events(tmp_path / "d.dat")
        assert back.t_us.tolist() == t and (back.width, back.height) == (304, 240)
    ev.t_us = np.array([100, 90, 120], np.int64)
    write_dat(tmp_path / "b.dat", ev)
    assert read_events(tmp_path / "b.dat").t_us.tolist() == [100, 100, 120]


def test_ecd_round_trip_and_bad_lines(random_events, tmp_path):
    from evaedge.events.ecd import EcdReader, write_ecd
    ev = random_events(3000, (240, 180), seed=7, t0_us=3811)
    write_ecd(tmp_path / "events.txt", ev)
    with EcdReader(tmp_path / "events.txt", block_bytes=5000) as src:
        assert (src.width, src.height) == (240, 180) and len(src._blocks) > 5
        assert as_tuples(src.read_all()) == as_tuples(ev)
    text = (tmp_path / "events.txt").read_bytes()
    (tmp_path / "cut.txt").write_bytes(text[:-6])
    with pytest.warns(TruncatedFileWarning):
        assert len(read_events(tmp_path / "cut.txt")) == 2999
    lines = text.split(b"\n")
    lines[1500] = b"0.5 12 x 1"
    (tmp_path / "bad.txt").write_bytes(b"\n".join(lines))
    with pytest.raises(EvaedgeError, match="line 1501 is not 't x y p'"):
        read_events(tmp_path / "bad.txt")


def test_ecd_other_spacing(tmp_path):
    (tmp_path / "events.txt").write_text("# comment\n0.000001000\t3  4 1\n  0.000003000 5 6 0\n")
    assert as_tuples(read_events(tmp_path / "events.txt")) == [(1, 3, 4, 1), (3, 5, 6, 0)]


def test_dat_and_raw_events_outside_declared_size(random_events, tmp_path):
    from evaedge.events.dat import write_dat
    from evaedge.events.raw import write_raw
    ev = random_events(1000, (304, 240), seed=8)
    ev.y[500] = 250
    write_dat(tmp_path / "o.dat", ev)
    with pytest.raises(EvaedgeError, match="outside the 304x240 sensor declared by the header"):
        read_events(tmp_path / "o.dat")
    write_raw(tmp_path / "o.raw", ev, evt="2.0")
    with pytest.raises(EvaedgeError, match="outside the 304x240"):
        read_events(tmp_path / "o.raw")


def test_mvsec_seconds_and_signed_polarity(tmp_path):
    from evaedge.events.mvsec import write_mvsec
    t_s = 1_504_645_177.0 + np.arange(5) * 1e-4
    write_mvsec(tmp_path / "m_data.hdf5", [1, 2, 3, 4, 345], [0, 1, 2, 3, 259], t_s,
                [-1, 1, 1, -1, 1])
    ev = read_events(tmp_path / "m_data.hdf5")
    assert (ev.width, ev.height) == (346, 260)
    assert ev.p.tolist() == [0, 1, 1, 0, 1]
    assert ev.t_us.tolist() == [1_504_645_177_000_000 + 100 * i for i in range(5)]


def test_bindump_round_trip(random_events, tmp_path):
    from evaedge.events.bindump import HEADER, write_bindump
    ev = random_events(1000, (64, 48), seed=9)
    write_bindump(tmp_path / "e.bin", ev)
    raw = (tmp_path / "e.bin").read_bytes()
    assert HEADER.unpack(raw[:24]) == (b"EVEDGEB1", 64, 48, 1000) and len(raw) == 24 + 16 * 1000
    assert as_tuples(read_events(tmp_path / "e.bin")) == as_tuples(ev)
    (tmp_path / "cut.bin").write_bytes(raw[:-5])
    with pytest.raises(EvaedgeError, match="truncated"):
        read_events(tmp_path / "cut.bin")


def test_no_warning_on_clean_files(real_file):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        read_events(real_file("evt2"))
