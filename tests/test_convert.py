"""`evaedge convert`: round trips to the DSEC layout and the bindump, crop / downscale, errors."""

from __future__ import annotations

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from evaedge.cli import app
from evaedge.errors import EvaedgeError
from evaedge.events import read_events
from evaedge.events.array import EventArray
from evaedge.events.transform import SpatialTransform, crop, downscale, parse_crop
from fixtures.real_data import REAL_FILES

runner = CliRunner()


def _convert(*args):
    return runner.invoke(app, ["convert", *map(str, args)])


def _same(a: EventArray, b: EventArray) -> bool:
    return all(np.array_equal(getattr(a, f), getattr(b, f)) for f in ("x", "y", "t_us", "p")) \
        and (a.width, a.height) == (b.width, b.height)


@pytest.mark.parametrize("name", sorted(REAL_FILES))
def test_real_file_to_dsec_round_trip(name, real_file, tmp_path):
    out = tmp_path / "events.h5"
    result = _convert(real_file(name), out, "--chunk", "20ms")
    assert result.exit_code == 0, result.output
    src = read_events(real_file(name))
    assert _same(read_events(out), src)
    with h5py.File(out) as f:
        assert int(f["t_offset"][()]) == int(src.t_us[0])
        ms = f["ms_to_idx"][()]
        t_rel = f["events/t"][()].astype(np.int64)
    k = np.arange(ms.size - 1)
    assert np.array_equal(ms[:-1], np.searchsorted(t_rel, k * 1000, side="left"))


def test_dsec_source_keeps_t_offset(dsec_file, tmp_path):
    out = tmp_path / "copy.h5"
    assert _convert(dsec_file.path, out).exit_code == 0
    with h5py.File(dsec_file.path) as a, h5py.File(out) as b:
        assert int(a["t_offset"][()]) == int(b["t_offset"][()])
        assert np.array_equal(a["events/t"][()], b["events/t"][()])


def test_crop_and_downscale_through_convert(real_file, tmp_path):
    out = tmp_path / "small.h5"
    result = _convert(real_file("evt2"), out, "--crop", "100,80,320,240", "--downscale", "2")
    assert result.exit_code == 0, result.output
    src, back = read_events(real_file("evt2")), read_events(out)
    expected = downscale(crop(src, 100, 80, 320, 240), 2)
    assert (back.width, back.height) == (160, 120) and _same(back, expected)
    inside = (src.x >= 100) & (src.x < 420) & (src.y >= 80) & (src.y < 320)
    assert len(back) == int(inside.sum()) > 0


def test_to_bin_round_trip(real_file, tmp_path):
    out = tmp_path / "events.bin"
    assert _convert(real_file("dat"), out).exit_code == 0
    raw = out.read_bytes()
    assert raw[:8] == b"EVEDGEB1" and len(raw) == 24 + 16 * REAL_FILES["dat"].count
    assert _same(read_events(out), read_events(real_file("dat")))
    assert _convert(real_file("dat"), tmp_path / "x.dat.out", "--to", "bin").exit_code == 0
    assert (tmp_path / "x.dat.out").read_bytes() == raw


def test_transforms(random_events):
    ev = random_events(5000, (100, 80), seed=1)
    c = crop(ev, 10, 20, 30, 40)
    keep = (ev.x >= 10) & (ev.x < 40) & (ev.y >= 20) & (ev.y < 60)
    assert (c.width, c.height) == (30, 40) and len(c) == int(keep.sum())
    assert np.array_equal(c.x, ev.x[keep] - 10) and np.array_equal(c.t_us, ev.t_us[keep])
    d = downscale(ev, 3)
    assert (d.width, d.height) == (34, 27) and int(d.x.max()) <= 33 and len(d) == len(ev)
    assert SpatialTransform(640, 480, (0, 0, 600, 400), 4).out_size == (150, 100)
    with pytest.raises(EvaedgeError, match="outside the 100x80"):
        crop(ev, 90, 0, 20, 10)
    with pytest.raises(ValueError, match="X,Y,W,H"):
        parse_crop("1,2,3")


@pytest.mark.parametrize("args, message", [
    (["--crop", "600,0,100,100"], "reaches outside the 640x480"),
    (["--to", "csv"], "--to must be h5 or bin"),
])
def test_convert_bad_options(real_file, tmp_path, args, message):
    result = _convert(real_file("evt2"), tmp_path / "o.h5", *args)
    assert result.exit_code != 0 and message in result.output
    assert not (tmp_path / "o.h5").exists()


def test_convert_bad_input_one_line(tmp_path):
    bad = tmp_path / "x.raw"
    bad.write_bytes(b"not an event file at all")
    result = _convert(bad, tmp_path / "o.h5")
    assert result.exit_code == 1 and result.output.count("\n") == 1
    assert "x.raw" in result.output and not (tmp_path / "o.h5").exists()
