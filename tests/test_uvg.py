"""Unified Voxel Grid: against brute-force loops, the documented exact arithmetic, and
batch == streaming for any chunking."""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from evaedge.uvg import UVGStream, normalize_bin, unified_voxel_grid, voxel_grid

H, W, TAU = 6, 7, 1000


def _events(n, seed, float_coords=False, t0=10_000, bins=5):
    """Events from before t0 − τ to after the last bin, with exact bin-boundary timestamps."""
    rng = np.random.default_rng(seed)
    t = rng.integers(t0 - 2 * TAU, t0 + (bins + 1) * TAU, n)
    t[: n // 8] = t0 + TAU * rng.integers(-1, bins + 1, n // 8)  # exactly on bin centres
    t = np.sort(t).astype(np.int64)
    if float_coords:
        x = rng.uniform(-0.7, W - 0.3, n).astype(np.float32)
        y = rng.uniform(-0.7, H - 0.3, n).astype(np.float32)
    else:
        x, y = rng.integers(0, W, n).astype(np.uint16), rng.integers(0, H, n).astype(np.uint16)
    return x, y, t, rng.integers(0, 2, n).astype(np.uint8)


def _brute_uvg(x, y, t, p, t0, bins):
    """The paper's definition, one event and one bin at a time, exact float weights."""
    out = np.zeros((bins, H, W))
    for xi, yi, ti, pi in zip(x, y, t, p):
        s = 1.0 if pi else -1.0
        for j in range(bins):
            tj = t0 + j * TAU
            if tj - TAU < ti < tj + TAU:
                _splat(out[j], float(xi), float(yi), s * (1 - abs(int(ti) - tj) / TAU))
    return out


def _splat(img, x, y, w):
    x0, y0 = math.floor(x), math.floor(y)
    for xc, wx in ((x0, 1 - (x - x0)), (x0 + 1, x - x0)):
        for yc, wy in ((y0, 1 - (y - y0)), (y0 + 1, y - y0)):
            if 0 <= xc < W and 0 <= yc < H:
                img[yc, xc] += w * wx * wy


def _brute_norm(v):
    out = np.zeros_like(v)
    nz = v != 0
    std = v[nz].std()
    out[nz] = (v[nz] - v[nz].mean()) / (std if std > 0 else 1)
    return out


@pytest.mark.parametrize("float_coords", [False, True])
@pytest.mark.parametrize("mode", ["none", "bin", "window"])
def test_uvg_matches_brute_force(float_coords, mode):
    x, y, t, p = _events(400, seed=1, float_coords=float_coords)
    got = unified_voxel_grid(x, y, t, p, t0_us=10_000, tau_us=TAU, bins=5, height=H, width=W,
                             normalize=mode)
    ref = _brute_uvg(x, y, t, p, 10_000, 5)
    if mode == "bin":
        ref = np.stack([_brute_norm(b) for b in ref])
    elif mode == "window":
        ref = _brute_norm(ref)
    assert got.dtype == np.float32 and got.shape == (5, H, W)
    # float coordinates: bilinear weights are quantised to 1/256 px (documented)
    atol = 0.1 if float_coords and mode != "none" else (0.05 if float_coords else 1e-5)
    np.testing.assert_allclose(got, ref, atol=atol, rtol=1e-5)
    assert np.count_nonzero(got) == np.count_nonzero(np.abs(ref) > 1e-12) or float_coords


def _corners(x, y):
    """Documented spatial weights: q = 1 at the pixel, or quantised bilinear (1/256 px)."""
    if isinstance(x, (int, np.integer)):
        return [(int(x), int(y), Fraction(1))]
    x0, y0 = math.floor(x), math.floor(y)
    qx = int(np.rint(np.float32(np.float32(x) - np.float32(x0)) * np.float32(256)))
    qy = int(np.rint(np.float32(np.float32(y) - np.float32(y0)) * np.float32(256)))
    return [(x0 + dx, y0 + dy, Fraction(wx * wy, 65536))
            for dx, wx in ((0, 256 - qx), (1, qx)) for dy, wy in ((0, 256 - qy), (1, qy))]


@pytest.mark.parametrize("float_coords", [False, True])
def test_bins_follow_the_documented_exact_arithmetic(float_coords):
    """A = Σ s·q·(τ − r | r) in exact rationals, bin = float32(A / τ): bit for bit with both
    builders (this is what the C runtime reproduces)."""
    x, y, t, p = _events(300, seed=2, float_coords=float_coords)
    a = np.empty((5, H, W), dtype=object)
    a[...] = Fraction(0)
    for xi, yi, ti, pi in zip(x, y, t, p):
        d = int(ti) - 10_000
        j, r = d // TAU, d % TAU
        s = 1 if pi else -1
        for xc, yc, q in _corners(xi, yi):
            if not (0 <= xc < W and 0 <= yc < H):
                continue
            if 0 <= j < 5:
                a[j, yc, xc] += s * q * (TAU - r)
            if 0 <= j + 1 < 5:
                a[j + 1, yc, xc] += s * q * r
    ref = np.array([np.float32(float(v) / TAU) for v in a.ravel()], np.float32).reshape(a.shape)
    got = unified_voxel_grid(x, y, t, p, t0_us=10_000, tau_us=TAU, bins=5, height=H, width=W,
                             normalize="none")
    np.testing.assert_array_equal(got, ref)
    streamed = UVGStream(t0_us=10_000, tau_us=TAU, height=H, width=W, normalize="none")
    bins = streamed.push(x, y, t, p) + streamed.advance_to(10_000 + 5 * TAU)
    np.testing.assert_array_equal(np.stack([b for _, b in bins[:5]]), ref)


def test_unsorted_push_gives_the_same_bins():
    x, y, t, p = _events(200, seed=6)
    order = np.random.default_rng(0).permutation(t.size)
    s = UVGStream(t0_us=10_000, tau_us=TAU, height=H, width=W, normalize="none")
    out = s.push(x[order], y[order], t[order], p[order]) + s.flush()
    batch = unified_voxel_grid(x, y, t, p, t0_us=10_000, tau_us=TAU, bins=len(out), height=H,
                               width=W, normalize="none")
    np.testing.assert_array_equal(np.stack([b for _, b in out]), batch)


def test_normalize_bin_is_the_documented_sequential_loop():
    rng = np.random.default_rng(3)
    b = np.where(rng.random((30, 40)) < 0.3, rng.normal(0, 2, (30, 40)), 0).astype(np.float32)
    vals = [float(v) for v in b.ravel() if v != 0]
    total = 0.0
    for v in vals:
        total += v
    mean = total / len(vals)
    sq = 0.0
    for v in vals:
        sq += (v - mean) * (v - mean)
    std = math.sqrt(sq / len(vals))
    ref = np.zeros_like(b)
    ref[b != 0] = np.array([(v - mean) / std for v in vals]).astype(np.float32)
    np.testing.assert_array_equal(normalize_bin(b), ref)


def test_normalize_bin_edge_cases():
    assert not normalize_bin(np.zeros((3, 3), np.float32)).any()
    b = np.zeros((3, 3), np.float32)
    b[0, 0] = b[1, 1] = 2.5  # std 0: only the mean is subtracted
    out = normalize_bin(b)
    assert not out.any() and out.dtype == np.float32
    b[2, 2] = -1.0
    out = normalize_bin(b)
    assert out[0, 1] == 0 and abs(out[b != 0].mean()) < 1e-6 and abs(out[b != 0].std() - 1) < 1e-6


def test_first_bin_has_full_support_before_t0():
    """Unlike the classic voxel grid, bin 0 takes events in (t0 − τ, t0)."""
    x, y = np.array([1, 2], np.uint16), np.array([1, 1], np.uint16)
    t, p = np.array([10_000 - 250, 10_000 - TAU], np.int64), np.array([1, 1], np.uint8)
    b = unified_voxel_grid(x, y, t, p, t0_us=10_000, tau_us=TAU, bins=2, height=H, width=W,
                           normalize="none")
    assert b[0, 1, 1] == np.float32(0.75) and b[0, 1, 2] == 0 and not b[1].any()


def test_voxel_grid_matches_brute_force():
    x, y, t, p = _events(300, seed=4)
    got = voxel_grid(x, y, t, p, bins=4, height=H, width=W)
    ref = np.zeros((4, H, W))
    t0, t1 = t.min(), t.max()
    for xi, yi, ti, pi in zip(x, y, t, p):
        tn = 3 * (ti - t0) / (t1 - t0)
        for b in range(4):
            ref[b, yi, xi] += (1 if pi else -1) * max(0.0, 1 - abs(tn - b))
    np.testing.assert_allclose(got, ref, atol=1e-5)


def _stream_all(x, y, t, p, cuts, mode, t0=10_000, quiet=()):
    stream = UVGStream(t0_us=t0, tau_us=TAU, height=H, width=W, normalize=mode)
    out = []
    bounds = [0, *sorted(cuts), len(t)]
    for lo, hi in zip(bounds[:-1], bounds[1:]):
        out += stream.push(x[lo:hi], y[lo:hi], t[lo:hi], p[lo:hi])
        if hi < len(t) and hi in quiet:
            out += stream.advance_to(int(t[hi]))
    out += stream.flush()
    return out


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 10**6), n=st.integers(0, 300), float_coords=st.booleans(),
       mode=st.sampled_from(["none", "bin"]), data=st.data())
def test_stream_equals_batch_for_any_chunking(seed, n, float_coords, mode, data):
    x, y, t, p = _events(n, seed, float_coords)
    cuts = data.draw(st.lists(st.integers(0, n), max_size=8))
    quiet = set(data.draw(st.lists(st.integers(0, n), max_size=3)))
    out = _stream_all(x, y, t, p, cuts, mode, quiet=quiet)
    assert [tj for tj, _ in out] == [10_000 + j * TAU for j in range(len(out))]
    if n:
        assert len(out) == max(0, (int(t.max()) - 10_000) // TAU + 1)  # flush: t_j <= last event
    if out:
        batch = unified_voxel_grid(x, y, t, p, t0_us=10_000, tau_us=TAU, bins=len(out), height=H,
                                   width=W, normalize=mode)
        np.testing.assert_array_equal(np.stack([b for _, b in out]), batch)


def test_emission_timing_advance_to_and_flush():
    s = UVGStream(t0_us=0, tau_us=TAU, height=H, width=W, normalize="none")
    one = lambda t: (np.array([1], np.uint16), np.array([1], np.uint16),  # noqa: E731
                     np.array([t], np.int64), np.array([1], np.uint8))
    assert s.push(*one(999)) == []  # bin 0 closes at t_0 + τ = 1000
    out = s.push(*one(1000))
    assert [t for t, _ in out] == [0] and out[0][1][1, 1] == np.float32(0.001)
    assert s.next_bin_t_us == TAU
    assert [t for t, _ in s.advance_to(3999)] == [1000, 2000]  # bin 3 needs 3000 + τ
    assert s.advance_to(3999) == []
    assert [t for t, _ in s.advance_to(4000)] == [3000]
    assert s.push(*one(4000)) == []  # not late: bin 3 got weight 0 from t = 4000
    with pytest.raises(ValueError, match="time order"):
        s.push(*one(3500))
    out = s.push(*one(5600))
    assert [t for t, _ in out] == [4000] and out[0][1][1, 1] == np.float32(1.0)
    out = s.flush()  # the rest with centre <= last event (5600): bin 5000 only
    assert [t for t, _ in out] == [5000] and out[0][1][1, 1] == np.float32(0.4)
    assert s.flush() == []


def test_quiet_stream_emits_zero_bins_and_rejects_window_mode():
    s = UVGStream(t0_us=0, tau_us=TAU, height=H, width=W)
    out = s.advance_to(5 * TAU)
    assert len(out) == 5 and not any(b.any() for _, b in out)
    with pytest.raises(ValueError, match="normalize"):
        UVGStream(t0_us=0, tau_us=TAU, height=H, width=W, normalize="window")


def test_bad_arguments():
    x, y, t, p = _events(10, seed=5)
    with pytest.raises(ValueError, match="outside"):
        unified_voxel_grid(x + 20, y, t, p, t0_us=10_000, tau_us=TAU, bins=3, height=H, width=W)
    with pytest.raises(ValueError, match="tau"):
        unified_voxel_grid(x, y, t, p, t0_us=10_000, tau_us=0, bins=3, height=H, width=W)


@pytest.mark.parametrize("float_coords", [False, True])
@pytest.mark.parametrize("mode", ["none", "bin"])
def test_sparse_bins_equal_dense_ones(float_coords, mode):
    """Bins with events on few pixels are built from those pixels only; bins with many take the
    dense path (one crosses the threshold half-way): both give the batch builder's bits."""
    h, w, tau, t0 = 120, 160, 1000, 0
    rng = np.random.default_rng(11)
    counts = [3, 400, 40, 2 * h * w, 0, 1500, 7]  # events per bin-width span; the 4th goes dense
    t = np.sort(np.concatenate([rng.integers(k * tau - tau, k * tau, c) for k, c in enumerate(counts)]))
    n = t.size
    if float_coords:
        x, y = rng.uniform(-0.5, w - 0.5, n).astype(np.float32), rng.uniform(-0.5, h - 0.5, n).astype(np.float32)
    else:
        x, y = rng.integers(0, w, n).astype(np.uint16), rng.integers(0, h, n).astype(np.uint16)
    x[: n // 3], y[: n // 3] = x[0], y[0]  # repeats: one pixel takes many events, some cancel
    p = rng.integers(0, 2, n).astype(np.uint8)
    s = UVGStream(t0_us=t0, tau_us=tau, height=h, width=w, normalize=mode)
    out = []
    for lo in range(0, n, 97):
        out += s.push(x[lo:lo + 97], y[lo:lo + 97], t[lo:lo + 97], p[lo:lo + 97])
    out += s.flush()
    batch = unified_voxel_grid(x, y, t, p, t0_us=t0, tau_us=tau, bins=len(out), height=h, width=w,
                               normalize=mode)
    assert len(out) == len(counts) - 1
    for k, (_, b) in enumerate(out):
        np.testing.assert_array_equal(b, batch[k], err_msg=f"bin {k}")


def test_drop_until_skips_bins_and_keeps_the_later_ones_exact():
    x, y, t, p = _events(3000, seed=8, bins=12)
    s = UVGStream(t0_us=10_000, tau_us=TAU, height=H, width=W)
    first = s.push(x[:200], y[:200], t[:200], p[:200])
    s.drop_until(10_000 + 8 * TAU)
    rest = s.push(x[200:], y[200:], t[200:], p[200:]) + s.flush()
    batch = unified_voxel_grid(x, y, t, p, t0_us=10_000, tau_us=TAU, bins=13, height=H, width=W)
    assert [tj for tj, _ in rest][0] == 10_000 + 8 * TAU
    for tj, b in first + rest:
        np.testing.assert_array_equal(b, batch[(tj - 10_000) // TAU])
