"""DSEC rectification: binning at the distorted pixel then `rectify_bin` equals the official
loader's per-event bilinear splat at the rectified position (uzh-rpg/DSEC representations.py)."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from evaedge.errors import EvaedgeError
from evaedge.events.rectify import Rectifier

H, W = 48, 64


def radial_map(k1: float = -0.15) -> np.ndarray:
    """A barrel-distortion-like map: rectified = centre + r·(1 + k1 r²), in pixels."""
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float64)
    cx, cy, f = (W - 1) / 2, (H - 1) / 2, W / 2
    u, v = (xx - cx) / f, (yy - cy) / f
    s = 1 + k1 * (u * u + v * v)
    return np.stack([cx + f * u * s, cy + f * v * s], axis=-1)


def official_splat(xr, yr, values):
    """The DSEC loader's splat for one bin, written per event (floor-based bilinear)."""
    out = np.zeros((H, W))
    for x, y, v in zip(xr, yr, values):
        x0, y0 = int(np.floor(x)), int(np.floor(y))
        for xi in (x0, x0 + 1):
            for yi in (y0, y0 + 1):
                if 0 <= xi < W and 0 <= yi < H:
                    out[yi, xi] += v * (1 - abs(xi - x)) * (1 - abs(yi - y))
    return out


def test_rectify_bin_equals_per_event_splat():
    rng = np.random.default_rng(0)
    n = 3000
    x, y = rng.integers(0, W, n), rng.integers(0, H, n)
    values = rng.choice([-1.0, 1.0], n) * rng.random(n)  # polarity × temporal weight
    distorted = np.zeros((H, W))
    np.add.at(distorted, (y, x), values)
    rect = Rectifier.from_map(radial_map())
    xr, yr = rect.rectify_events(x, y)
    expected = official_splat(xr.astype(np.float64), yr.astype(np.float64), values)
    got = rect.rectify_bin(distorted.astype(np.float32))
    assert got.dtype == np.float32 and got.shape == (H, W)
    np.testing.assert_allclose(got, expected, atol=2e-5)
    assert not np.allclose(got, distorted, atol=1e-3)  # the map did move things


def test_identity_and_half_pixel_shift():
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float64)
    b = np.zeros((H, W), np.float32)
    b[10, 20] = 2.0
    assert np.array_equal(Rectifier(np.stack([xx, yy], -1)).rectify_bin(b), b)
    shifted = Rectifier(np.stack([xx + 0.5, yy], -1)).rectify_bin(b)
    assert shifted[10, 20] == pytest.approx(1.0) and shifted[10, 21] == pytest.approx(1.0)
    assert shifted.sum() == pytest.approx(2.0)


def test_outside_and_nan_entries_are_dropped():
    rmap = radial_map()
    rmap[5, 5] = np.nan
    rmap[6, 6] = (-3.0, 2.0)
    b = np.zeros((H, W), np.float32)
    b[5, 5] = b[6, 6] = 1.0
    assert Rectifier(rmap).rectify_bin(b).sum() == 0.0


def test_from_file_and_errors(tmp_path):
    path = tmp_path / "rectify_map.h5"
    with h5py.File(path, "w") as f:
        f.create_dataset("rectify_map", data=radial_map().astype(np.float32))
    rect = Rectifier(path)
    assert (rect.height, rect.width) == (H, W)
    with pytest.raises(EvaedgeError, match="does not match"):
        rect.rectify_bin(np.zeros((H + 1, W), np.float32))
    with h5py.File(tmp_path / "other.h5", "w") as f:
        f.create_dataset("x", data=np.zeros(3))
    with pytest.raises(EvaedgeError, match="no 'rectify_map' dataset"):
        Rectifier(tmp_path / "other.h5")
