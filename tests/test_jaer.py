"""jAER-era readers: AEDAT 2.0 (DVS128 and DAVIS layouts, from the AEChip header or --sensor) and
AEDAT 3.1 (polarity packets as DVS128 Gesture stores them). Checksums over (x, y, p, t) against
an independent decoder (tests/fixtures/jaer_files.py), round trips of known events, roll-overs,
skipped special events, and one clear line for each kind of bad file; `--size` for formats that
carry no sensor size."""

from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

from evaedge.cli import app
from evaedge.errors import EvaedgeError
from evaedge.events import open_events, read_events
from evaedge.events.array import EventArray
from evaedge.events.ecd import write_ecd
from evaedge.events.registry import detect_format
from evaedge.events.scan import TruncatedFileWarning
from fixtures.jaer_files import CHIPS, aedat2_bytes, aedat31_bytes, checksum, decode_independently

SIZES = {"dvs128": (128, 128), "davis240": (240, 180), "davis346": (346, 260)}


def _events(n: int, size, seed: int = 0, t0_us: int = 5_000, span_us: int = 200_000) -> EventArray:
    rng = np.random.default_rng(seed)
    return EventArray(rng.integers(0, size[0], n).astype(np.uint16),
                      rng.integers(0, size[1], n).astype(np.uint16),
                      np.sort(rng.integers(t0_us, t0_us + span_us, n)).astype(np.int64),
                      rng.integers(0, 2, n).astype(np.uint8), *size)


def _assert_events(got: EventArray, want: EventArray) -> None:
    for f in ("x", "y", "t_us", "p"):
        np.testing.assert_array_equal(getattr(got, f), getattr(want, f), err_msg=f)


@pytest.mark.parametrize("sensor", ["dvs128", "davis240", "davis346"])
def test_aedat2_decodes_as_the_independent_decoder(tmp_path, sensor):
    size = SIZES[sensor]
    ev = _events(20_000, size, seed=1)
    layout = "dvs128" if sensor == "dvs128" else "davis"
    data = aedat2_bytes(ev, layout, CHIPS[sensor], specials=300, seed=2)
    path = tmp_path / "rec.aedat"
    path.write_bytes(data)
    assert detect_format(path) == "aedat2"
    with open_events(path) as src:
        assert (src.width, src.height) == size
        got = src.read_all()
        parts = list(src.chunks(30_000))
    ref = decode_independently(data, layout, size)
    assert checksum(got.x, got.y, got.p, got.t_us) == checksum(ref["x"], ref["y"], ref["p"], ref["t"])
    _assert_events(got, ev)  # the specials are skipped, nothing else
    _assert_events(EventArray.concatenate(parts, *size), ev)


def test_aedat2_time_rolls_over_and_small_steps_back_are_clamped(tmp_path):
    ev = _events(5_000, (128, 128), seed=3, t0_us=(1 << 32) - 50_000, span_us=100_000)
    data = aedat2_bytes(ev, "dvs128", CHIPS["dvs128"])
    path = tmp_path / "wrap.aedat"
    path.write_bytes(data)
    got = read_events(path)
    assert int(got.t_us[-1]) > 1 << 32
    _assert_events(got, ev)
    ref = decode_independently(data, "dvs128", (128, 128))
    assert checksum(got.x, got.y, got.p, got.t_us) == checksum(ref["x"], ref["y"], ref["p"], ref["t"])


def test_aedat2_chip_from_sensor_option_and_clear_errors(tmp_path):
    ev = _events(1_000, (240, 180), seed=4)
    path = tmp_path / "nochip.aedat"
    path.write_bytes(aedat2_bytes(ev, "davis", None))
    with pytest.raises(EvaedgeError, match="without an '# AEChip:' header line: pass --sensor"):
        read_events(path)
    _assert_events(read_events(path, sensor="davis240"), ev)
    with pytest.raises(EvaedgeError, match="--sensor 'davis999' is not one of"):
        read_events(path, sensor="davis999")
    odd = tmp_path / "odd.aedat"
    odd.write_bytes(aedat2_bytes(ev, "davis", "org.example.MysteryChip"))
    with pytest.raises(EvaedgeError, match="chip class 'org.example.MysteryChip'"):
        read_events(odd)
    big = tmp_path / "big.aedat"
    big.write_bytes(aedat2_bytes(_events(100, (346, 260)), "davis", CHIPS["davis240"]))
    with pytest.raises(EvaedgeError, match=r"outside the 240x180 DAVIS240 sensor \(AEChip header"):
        read_events(big)
    with pytest.raises(EvaedgeError, match=r"outside the 240x180 DAVIS240 sensor \(--sensor option"):
        read_events(big, sensor="davis240")
    with pytest.raises(EvaedgeError, match="--sensor applies to AEDAT 2.0 files"):
        read_events(_ecd(tmp_path), sensor="dvs128")


def _ecd(tmp_path):
    path = tmp_path / "events.txt"
    write_ecd(path, _events(10, (64, 32)))
    return path


def test_aedat2_cut_inside_a_record_keeps_the_complete_ones(tmp_path):
    ev = _events(1_000, (128, 128), seed=5)
    path = tmp_path / "cut.aedat"
    path.write_bytes(aedat2_bytes(ev, "dvs128", CHIPS["dvs128"])[:-3])
    with pytest.warns(TruncatedFileWarning, match="ends inside an 8-byte AEDAT 2.0 record"):
        got = read_events(path)
    _assert_events(got, ev[:-1])


def test_aedat31_decodes_as_the_independent_decoder(tmp_path):
    """DVS128 Gesture's layout: polarity packets of source 1, special packets between, events
    without the valid mark, unused capacity, a time beyond 2^31 µs (eventTSOverflow)."""
    ev = _events(30_000, (128, 128), seed=6, t0_us=(1 << 31) - 100_000, span_us=300_000)
    data = aedat31_bytes(ev, "DVS128", packet_events=700, invalid_every=9)
    path = tmp_path / "user01_fluorescent.aedat"
    path.write_bytes(data)
    assert detect_format(path) == "aedat3"
    with open_events(path) as src:
        assert (src.width, src.height) == (128, 128) and src.size_origin.startswith("source header")
        got = src.read_all()
        assert int(got.t_us[-1]) > 1 << 31
    ref = decode_independently(data)
    assert checksum(got.x, got.y, got.p, got.t_us) == checksum(ref["x"], ref["y"], ref["p"], ref["t"])
    _assert_events(got, ev)


def test_aedat31_small_blocks_read_the_same(tmp_path):
    from evaedge.events.aedat3 import Aedat3Reader

    ev = _events(8_000, (346, 260), seed=7)
    path = tmp_path / "davis.aedat"
    path.write_bytes(aedat31_bytes(ev, "DAVIS346B", packet_events=300))
    with Aedat3Reader(path, block_bytes=4096) as src:
        assert (src.width, src.height) == (346, 260)
        _assert_events(src.read_all(), ev)
        _assert_events(src.read(ev.t_us[100], ev.t_us[5000]), ev.time_slice(ev.t_us[100], ev.t_us[5000]))


@pytest.mark.parametrize("damage, match", [
    (lambda d, at: d[:at + 28 + 40], "ends inside a packet at byte"),
    (lambda d, at: d[:at + 10], "ends inside a packet header at byte"),
])
def test_aedat31_truncated_keeps_the_packets_before(tmp_path, damage, match):
    ev = _events(2_000, (128, 128), seed=8)
    data = aedat31_bytes(ev, packet_events=500, extra_packets=False)
    second = data.index(b"#!END-HEADER\r\n") + 14 + 28 + 8 * 503  # the second packet's header
    path = tmp_path / "cut.aedat"
    path.write_bytes(damage(data, second))
    with pytest.warns(TruncatedFileWarning, match=match):
        got = read_events(path)
    _assert_events(got, ev[:500])


@pytest.mark.parametrize("header, match", [
    ((1, 1, 4, 4, 0, 10, 5, 5), "polarity events of 4 bytes"),
    ((1, 1, 8, 4, 0, 10, 50, 5), "cannot all hold"),
    ((1, 1, 8, 4, -1, 10, 5, 5), "cannot all hold"),
    ((1, 1, 0, 4, 0, 10, 5, 5), "cannot all hold"),
])
def test_aedat31_impossible_packet_headers_are_one_line(tmp_path, header, match):
    import struct

    data = aedat31_bytes(_events(10, (128, 128)), packet_events=10, extra_packets=False)
    at = data.index(b"#!END-HEADER\r\n") + 14
    path = tmp_path / "bad.aedat"
    path.write_bytes(data[:at] + struct.pack("<hhiiiiii", *header) + data[at + 28:])
    with pytest.raises(EvaedgeError, match=match) as info:
        read_events(path)
    assert str(path) in str(info.value)


def test_aedat31_without_end_of_header_is_one_line(tmp_path):
    path = tmp_path / "noend.aedat"
    path.write_bytes(b"#!AER-DAT3.1\r\n#Format: RAW\r\n" + b"\x01\x00" * 20)
    with pytest.raises(EvaedgeError, match="without its '#!END-HEADER' line"):
        read_events(path)


def test_cli_converts_an_aedat2_file_with_sensor_and_reports_bad_ones(tmp_path):
    ev = _events(2_000, (128, 128), seed=9)
    path = tmp_path / "old.aedat"
    path.write_bytes(aedat2_bytes(ev, "dvs128", None))
    result = CliRunner().invoke(app, ["convert", str(path), str(tmp_path / "a.h5")])
    assert result.exit_code == 1 and result.stderr.count("\n") == 1 and "--sensor" in result.stderr
    result = CliRunner().invoke(app, ["convert", str(path), str(tmp_path / "a.h5"), "--sensor", "dvs128"])
    assert result.exit_code == 0, result.stderr
    _assert_events(read_events(tmp_path / "a.h5"), ev)


# -- --size: formats that do not carry the sensor size --------------------------------------------

def test_size_sets_the_sensor_of_an_ecd_file_and_checks_its_events(tmp_path):
    ev = _events(500, (128, 128), seed=10)
    path = tmp_path / "events.txt"
    write_ecd(path, ev)
    with open_events(path) as src:
        assert (src.width, src.height) == (240, 180)  # the ECD default a 128x128 recording fits
    with open_events(path, size=(128, 128)) as src:
        assert (src.width, src.height) == (128, 128)
        assert (src.read_all().width, src.read_all().height) == (128, 128)
    with pytest.raises(EvaedgeError, match=r"events outside the 100x128 sensor given by --size"):
        open_events(path, size=(100, 128))


def test_size_must_match_a_declared_size(tmp_path):
    ev = _events(100, (128, 128), seed=11)
    path = tmp_path / "dvs.aedat"
    path.write_bytes(aedat2_bytes(ev, "dvs128", CHIPS["dvs128"]))
    assert (open_events(path, size=(128, 128)).width) == 128
    with pytest.raises(EvaedgeError, match=r"--size 240x180, but the recording declares 128x128"):
        open_events(path, size=(240, 180))


@pytest.mark.parametrize("command", ["run", "convert"])
def test_size_option_on_the_commands(tmp_path, command, toy_onnx):
    ev = _events(3_000, (64, 32), seed=12, span_us=120_000)
    path = tmp_path / "events.txt"
    write_ecd(path, ev)
    out = tmp_path / "out.h5"
    args = ["run", str(path), "-m", str(toy_onnx), "-o", str(out)] if command == "run" \
        else ["convert", str(path), str(out)]
    bad = CliRunner().invoke(app, args + ["--size", "60x32"])
    assert bad.exit_code == 1 and "outside the 60x32 sensor given by --size" in bad.stderr
    assert bad.stderr.count("\n") == 1 and not out.exists()
    malformed = CliRunner().invoke(app, args + ["--size", "64by32"])
    assert malformed.exit_code == 2 and "expected WxH" in malformed.stderr
    ok = CliRunner().invoke(app, args + ["--size", "64x32"])
    assert ok.exit_code == 0, ok.stderr
    assert "64x32" in ok.stdout
