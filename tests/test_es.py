"""Event Stream (.es) reader: DVS and ATIS streams from the encoder of tests/fixtures/es_files.py
(written from the specification) decode exactly, in blocks of any size and in chunks; long gaps
(overflow bytes), reset bytes, ATIS threshold crossings, bytes inside events that look like
overflows, corner pixels; and one clear line for each kind of bad file."""

from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

from evaedge.cli import app
from evaedge.errors import EvaedgeError
from evaedge.events import open_events, read_events
from evaedge.events.array import EventArray
from evaedge.events.es import EventStreamReader, _idle_tokens
from evaedge.events.registry import detect_format
from evaedge.events.scan import TruncatedFileWarning
from fixtures.es_files import es_bytes, es_header

runner = CliRunner()


def _events(n: int, size, seed: int = 0, long_gaps: int = 20) -> EventArray:
    """Bursts at one µs, small steps, and `long_gaps` gaps of up to 3 s (thousands of overflow
    bytes); the four corners; x and y whose low byte reads 0xFC..0xFF (overflow-like bytes inside
    events)."""
    rng = np.random.default_rng(seed)
    w, h = size
    steps = rng.choice([0, 0, 1, 62, 63, 126, 127, 128, 254, 255, 1000], n)
    steps[rng.integers(0, n, long_gaps)] = rng.integers(100_000, 3_000_000, long_gaps)
    steps[0] = 5_000  # the first event counts from 0: overflow bytes before it
    x = rng.integers(0, w, n)
    y = rng.integers(0, h, n)
    for column, values in ((x, range(w)), (y, range(h))):
        tricky = [v for v in values if (v if column is x else h - 1 - v) & 0xFF >= 0xFC]
        if tricky:
            column[rng.integers(0, n, n // 10)] = rng.choice(tricky, n // 10)
    x[:4], y[:4] = [0, w - 1, 0, w - 1], [0, 0, h - 1, h - 1]
    return EventArray(x.astype(np.uint16), y.astype(np.uint16), np.cumsum(steps).astype(np.int64),
                      rng.integers(0, 2, n).astype(np.uint8), w, h)


def _assert_events(got: EventArray, want: EventArray) -> None:
    for f in ("x", "y", "t_us", "p"):
        np.testing.assert_array_equal(getattr(got, f), getattr(want, f), err_msg=f)
    assert got.x.dtype == np.uint16 and got.t_us.dtype == np.int64 and got.p.dtype == np.uint8


@pytest.mark.parametrize("kind, size", [("dvs", (320, 240)), ("dvs", (1280, 720)), ("atis", (304, 260))])
def test_decodes_as_encoded(tmp_path, kind, size):
    ev = _events(20_000, size, seed=1)
    path = tmp_path / "rec.es"
    path.write_bytes(es_bytes(ev, kind, resets=30, crossings=3_000 if kind == "atis" else 0))
    assert detect_format(path) == "es"
    got = read_events(path)
    assert (got.width, got.height) == size
    _assert_events(got, ev)
    with open_events(path) as src:
        assert (src.num_events, src.t_start_us, src.t_end_us) == (len(ev), ev.t_us[0], ev.t_us[-1] + 1)
        _assert_events(EventArray.concatenate(list(src.chunks(40_000)), *size), ev)
        a, b = int(ev.t_us[3000]), int(ev.t_us[9000])
        _assert_events(src.read(a, b), ev.time_slice(a, b))


@pytest.mark.parametrize("block_bytes", [5, 6, 9, 64, 4099])
def test_blocks_of_any_size_read_the_same(tmp_path, block_bytes):
    """A block boundary inside an event or a run of overflow bytes: the event is read whole."""
    ev = _events(1_500, (346, 260), seed=2, long_gaps=3)
    path = tmp_path / "rec.es"
    path.write_bytes(es_bytes(ev, "atis", resets=10, crossings=500))
    with EventStreamReader(path, block_bytes=block_bytes) as src:
        assert len(src._blocks) > 1
        _assert_events(src.read_all(), ev)


def test_idle_tokens_follow_the_state_machine():
    """The vectorised phase machine against the byte-by-byte one, on short and long runs of 0xFF."""
    rng = np.random.default_rng(3)
    for n, share in [(1, 0.5), (2, 0.5), (7, 0.5), (100, 0.4), (5000, 0.4), (5000, 0.9), (5000, 0.98)]:
        data = np.where(rng.random(n) < share, 0xFF, rng.integers(0, 0xFE, n)).astype(np.uint8)
        idle, pos = [], 0
        while pos < n:
            if data[pos] == 0xFF:
                idle.append(pos)
            pos += 1 if data[pos] == 0xFF else 5
        maybe = np.flatnonzero(data == 0xFF)
        assert maybe[_idle_tokens(maybe)].tolist() == idle


def test_truncated_inside_an_event_keeps_the_complete_ones(tmp_path):
    ev = _events(1_000, (128, 128), seed=4)
    path = tmp_path / "cut.es"
    path.write_bytes(es_bytes(ev)[:-2])
    with pytest.warns(TruncatedFileWarning, match="ends inside a 5-byte DVS event"):
        got = read_events(path)
    _assert_events(got, ev[:-1])
    result = runner.invoke(app, ["convert", str(path), str(tmp_path / "out.h5")])
    assert result.exit_code == 0, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"warning: {path}: ends inside"), result.stderr
    _assert_events(read_events(tmp_path / "out.h5"), ev[:-1])


def _bad_files():
    ev = _events(50, (64, 48), seed=5)
    good = es_bytes(ev)
    off = es_bytes(EventArray(ev.x, ev.y, ev.t_us, ev.p, 64, 48))
    off = off[:20] + bytes([0x03, 64, 0, 0, 0]) + off[20:]  # x = 64 on a 64-pixel-wide sensor
    return [
        ("cut-header", good[:18], "truncated inside the Event Stream header"),
        ("signature", b"Event Strean" + good[12:], "named like an Event Stream file, but its content is not one"),
        ("off-sensor", off, "pixel (64, 0) (y from the bottom row, as stored) is outside the 64x48 sensor"),
        ("empty", es_header(64, 48), "contains no events"),
        ("version", es_header(64, 48, version=(1, 0, 0)) + good[20:], "Event Stream version 1.0.0 is not supported"),
        ("color", es_header(64, 48, "color") + good[20:], "Event Stream of color events is not supported"),
        ("size", es_header(0, 48) + good[20:], "sensor size 0x48 from the header"),
    ]


@pytest.mark.parametrize("name, data, match", _bad_files(), ids=[c[0] for c in _bad_files()])
def test_bad_files_are_one_clear_line(tmp_path, name, data, match):
    path = tmp_path / "bad.es"
    path.write_bytes(data)
    with pytest.raises(EvaedgeError) as info:
        read_events(path)
    assert str(info.value).startswith(str(path)) and match in str(info.value), info.value
    result = runner.invoke(app, ["convert", str(path), str(tmp_path / "out.h5")])
    assert result.exit_code == 1, result.output
    lines = [line for line in result.stderr.strip().splitlines() if line]
    assert len(lines) == 1 and lines[0] == f"error: {info.value}", result.stderr
    assert "Traceback" not in result.output + result.stderr
    assert not (tmp_path / "out.h5").exists()
