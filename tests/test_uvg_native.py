"""evaedge.native.uvg_native: the C UVG builder behind UVGStream's calls, and FlowStream's choice of builder.

Same bins bit for bit (chunked pushes, advance_to, flush, drop_until for the live mode), the same
errors for late events and off-sensor coordinates, and the same flows out of FlowStream.
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pytest

from evaedge.errors import EvaedgeError
from evaedge.uvg import UVGStream

pytestmark = pytest.mark.c

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def native():
    """evaedge.native.uvg_native with the C library loaded (the package's, from `pip install -e .`;
    else the C runtime, built first if missing)."""
    from evaedge.native import library, uvg_native

    if library.native_library() is None:
        done = subprocess.run([str(REPO / "scripts" / "build_c.sh")], capture_output=True, text=True,
                              timeout=600)
        assert done.returncode == 0, done.stderr[-3000:]
        library.reset()
    assert uvg_native.native_available()
    return uvg_native


def _events(n, h, w, span_us, seed=0):
    rng = np.random.default_rng(seed)
    t = np.sort(rng.integers(0, span_us, n)).astype(np.int64)
    return (rng.integers(0, w, n).astype(np.uint16), rng.integers(0, h, n).astype(np.uint16), t,
            rng.integers(0, 2, n).astype(np.uint8))


def _run(stream, events, chunk, drop_at=None):
    x, y, t, p = events
    out = []
    for lo in range(0, len(t), chunk):
        if drop_at is not None and lo >= len(t) // 2:
            stream.drop_until(drop_at)
        out += stream.push(x[lo:lo + chunk], y[lo:lo + chunk], t[lo:lo + chunk], p[lo:lo + chunk])
        assert stream.next_bin_t_us == stream.t0_us + stream._next * stream.tau_us
    out += stream.advance_to(int(t[-1]) + 3000)
    return out + stream.flush()


@pytest.mark.parametrize("normalize", ["bin", "none"])
@pytest.mark.parametrize("chunk", [1, 97, 5000])
def test_bins_equal_numpy(native, normalize, chunk):
    h, w = 26, 35  # odd sizes: rows are not multiples of a SIMD width
    events = _events(6000, h, w, 60_000)
    a = _run(UVGStream(-700, 1000, h, w, normalize), events, chunk)
    b = _run(native.NativeUVGStream(-700, 1000, h, w, normalize), events, chunk)
    assert [t for t, _ in b] == [t for t, _ in a] and len(a) > 50
    for (_, u), (_, v) in zip(a, b):
        assert v.dtype == np.float32 and v.shape == (h, w)
        np.testing.assert_array_equal(v, u)


def test_drop_until_skips_the_same_bins(native):
    h, w = 20, 30
    events = _events(4000, h, w, 80_000, seed=3)
    a = _run(UVGStream(0, 1000, h, w), events, 400, drop_at=60_000)
    b = _run(native.NativeUVGStream(0, 1000, h, w), events, 400, drop_at=60_000)
    assert [t for t, _ in b] == [t for t, _ in a]
    assert 59_000 not in [t for t, _ in a] and 60_000 in [t for t, _ in a]
    for (_, u), (_, v) in zip(a, b):
        np.testing.assert_array_equal(v, u)


@pytest.mark.parametrize("dtype", [np.int64, np.uint16])  # uint16: checked by one C pass
def test_same_errors_as_numpy(native, dtype):
    def xy(v):
        return np.array(v, dtype)

    for cls in (UVGStream, native.NativeUVGStream):
        s = cls(0, 1000, 8, 8)
        s.push(xy([1]), xy([1]), [2500], [1])  # emits bins 0 and 1
        with pytest.raises(ValueError, match="arrived after bin 1 was emitted"):
            s.push(xy([1, 2]), xy([1, 1]), [3000, 1500], [1, 1])
        with pytest.raises(ValueError, match="outside the 8x8 sensor"):
            s.push(xy([1, 8]), xy([1, 1]), [3000, 3001], [1, 1])
        with pytest.raises(ValueError, match="outside the 8x8 sensor"):
            s.push(xy([1]), xy([8]), [3000], [1])


def test_events_summary(native):
    from evaedge.native.cruntime import _EventArrays

    def summary(x, y, t, h=8, w=8):
        s = _EventArrays(np.array(x, np.uint16), np.array(y, np.uint16), t, np.ones(len(t), np.uint8))
        s = s.summary(h, w)
        return s.outside, s.sorted, s.t_min_us

    assert summary([], [], []) == (0, 1, 0)
    assert summary([7, 0], [7, 0], [5, 5]) == (0, 1, 5)  # equal times are in order
    assert summary([7, 0, 3], [0, 7, 2], [9, 4, 6]) == (0, 0, 4)
    assert summary([0, 8], [0, 0], [-3, 2]) == (1, 1, -3)
    assert summary([0] * 40 + [1], [0] * 40 + [9], list(range(41)), h=9)[0] == 1  # past a SIMD width


def test_unsorted_push_is_sorted_like_numpy(native):
    events = _events(500, 10, 12, 20_000, seed=5)
    order = np.random.default_rng(1).permutation(500)
    shuffled = tuple(a[order] for a in events)
    a = UVGStream(0, 1000, 10, 12).push(*shuffled)
    b = native.NativeUVGStream(0, 1000, 10, 12).push(*shuffled)
    assert len(a) == len(b) > 10
    for (_, u), (_, v) in zip(a, b):
        np.testing.assert_array_equal(v, u)


def test_builder_choice(native, monkeypatch):
    assert native.resolve_builder("c") == "c" and native.resolve_builder("numpy") == "numpy"
    monkeypatch.setenv("EVAEDGE_UVG", "numpy")
    assert native.resolve_builder() == "numpy"
    assert isinstance(native.uvg_stream(0, 1000, 4, 4), UVGStream)
    monkeypatch.setenv("EVAEDGE_UVG", "auto")
    assert isinstance(native.uvg_stream(0, 1000, 4, 4), native.NativeUVGStream)
    monkeypatch.setenv("EVAEDGE_UVG", "fortran")
    with pytest.raises(EvaedgeError, match="unknown UVG builder 'fortran'"):
        native.resolve_builder()


def test_flowstream_flows_equal_with_either_builder(native, toy_onnx):
    """The toy step graph's flow is the running sum of its bins: any bin difference shows."""
    from evaedge.runtime.session import Runtime

    runtime = Runtime(toy_onnx, threads=1)
    h, w = runtime.contract.height, runtime.contract.width
    x, y, t, p = _events(30_000, h, w, 120_000, seed=7)
    frames = {}
    for builder in ("numpy", "c"):
        stream = runtime.stream(height=h, width=w, uvg_builder=builder)
        assert stream.uvg_builder == builder
        frames[builder] = [f for lo in range(0, len(t), 2048)
                           for f in stream.push(x[lo:lo + 2048], y[lo:lo + 2048], t[lo:lo + 2048],
                                                p[lo:lo + 2048])] + stream.flush()
    assert len(frames["c"]) == len(frames["numpy"]) > 10
    for a, b in zip(frames["numpy"], frames["c"]):
        assert (a.t_us, a.window_start_us, a.bin_index) == (b.t_us, b.window_start_us, b.bin_index)
        np.testing.assert_array_equal(b.flow, a.flow)


def test_mismatched_arrays_are_refused_and_empty_pushes_accepted(native):
    """C reads every array by the length of t: arrays of other lengths must never reach it."""
    from evaedge.native.cruntime import CUVGStream

    for cls in (UVGStream, native.NativeUVGStream, CUVGStream):
        s = cls(0, 1000, 8, 8)
        with pytest.raises(ValueError, match="1-D arrays of one length"):
            s.push(np.array([1], np.uint16), np.array([1, 2, 3], np.uint16), [10, 20, 3000], [1, 1, 1])
        with pytest.raises(ValueError, match="1-D arrays of one length"):
            s.push(np.ones((2, 2), np.uint16), np.ones((2, 2), np.uint16), [1, 2, 3, 4], [1, 1, 1, 1])
        assert s.push([], [], [], []) == []
        assert len(s.push([1], [1], [2500], [1])) == 2  # still usable: bins 0 and 1
