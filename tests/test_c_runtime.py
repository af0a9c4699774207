"""The C runtime (runtime/, libevaedge.so) through ctypes and through its example program.

Parity: the C UVG builder gives the very bins of evaedge.uvg (bit for bit), and the C stream the
flows of evaedge.runtime.FlowStream (within 1e-5) on the same events and model. The library is
built by scripts/build_c.sh (test.sh runs it first); if only the script is there, it is run here.
"""

from __future__ import annotations

import ctypes as C
import os
import shutil
import subprocess
import threading
from pathlib import Path

import numpy as np
import pytest

from evaedge import __version__
from evaedge.runtime.session import Runtime
from evaedge.runtime.stream import FlowStream
from evaedge.uvg import UVGStream
from fixtures.c_toy import toy_events

pytestmark = pytest.mark.c

REPO = Path(__file__).resolve().parents[1]
BUILD_SCRIPT = REPO / "scripts" / "build_c.sh"
BUILD = REPO / "runtime" / "build"
PARITY_ATOL = 1e-5


@pytest.fixture(scope="module")
def cr():
    """evaedge.native.cruntime with the library loaded (built first if missing)."""
    if not BUILD_SCRIPT.exists():
        pytest.skip("scripts/build_c.sh is absent: no C runtime in this tree")
    from evaedge.native import cruntime

    if not cruntime.library_path().is_file():
        done = subprocess.run([str(BUILD_SCRIPT)], capture_output=True, text=True, timeout=600)
        assert done.returncode == 0, f"scripts/build_c.sh failed:\n{done.stderr[-3000:]}"
    cruntime.load_library()
    return cruntime


def _chunks(n: int, size: int):
    return [slice(lo, lo + size) for lo in range(0, n, size)]


def _push_all(stream, events, size):
    x, y, t, p = events
    out = []
    for sl in _chunks(len(t), size):
        out += stream.push(x[sl], y[sl], t[sl], p[sl])
    return out + stream.flush()


def _accept_all(stream, events, size):
    """The sherpa-onnx-style calls: accept a chunk, then next() until it is used up."""
    x, y, t, p = events
    out = []
    for sl in _chunks(len(t), size):
        stream.accept(x[sl], y[sl], t[sl], p[sl])
        while (frame := stream.next()) is not None:
            out.append(frame)
    return out + stream.flush()


def _status(exc) -> str:
    return exc.value.status


# -- versions, symbols ---------------------------------------------------------------------------

def test_versions(cr):
    import onnxruntime

    version, ort_version = cr.versions()
    assert version == __version__
    assert ort_version == onnxruntime.__version__  # built against the wheel of this environment


def test_only_evaedge_symbols_are_exported(cr):
    if shutil.which("nm") is None:
        pytest.skip("nm is not installed")
    out = subprocess.run(["nm", "-D", "--defined-only", str(cr.library_path())], capture_output=True,
                         text=True, check=True).stdout
    names = [line.split()[-1].split("@")[0] for line in out.splitlines() if line.strip()]
    names = [n for n in names if n != "EVAEDGE_0"]  # the version node of evaedge.map
    assert "evaedge_stream_push" in names and "evaedge_ort_version" in names
    assert [n for n in names if not n.startswith("evaedge_")] == []


# -- API errors ----------------------------------------------------------------------------------

def test_bad_model_path(cr, tmp_path):
    missing = tmp_path / "nope.onnx"
    with pytest.raises(cr.CRuntimeError) as exc:
        cr.CRuntime(missing)
    assert _status(exc) == "EVAEDGE_ERR_IO" and str(missing) in str(exc.value)


def test_not_an_onnx_file(cr, tmp_path):
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"this is not a protobuf" * 10)
    with pytest.raises(cr.CRuntimeError) as exc:
        cr.CRuntime(junk)
    assert _status(exc) == "EVAEDGE_ERR_MODEL" and "not a loadable ONNX model" in str(exc.value)


def test_spinning_modes_load_and_a_bad_one_is_refused(cr, c_toy_models):
    """allow_spinning 0/1/2 (Runtime's off/always/step, by name too) load; 3 is an argument error."""
    for spin in (0, 1, 2, "step", "always"):
        with cr.CRuntime(c_toy_models["fixed"], allow_spinning=spin) as rt:
            assert rt.info["height"] > 0
    with pytest.raises(cr.CRuntimeError) as exc:
        cr.CRuntime(c_toy_models["fixed"], allow_spinning=3)
    assert _status(exc) == "EVAEDGE_ERR_ARGUMENT" and "allow_spinning must be 0, 1 or 2" in str(exc.value)


def test_onnx_without_evaedge_metadata(cr, c_toy_models):
    with pytest.raises(cr.CRuntimeError) as exc:
        cr.CRuntime(c_toy_models["no_metadata"])
    assert _status(exc) == "EVAEDGE_ERR_CONTRACT"
    assert "not an evaedge step graph" in str(exc.value)


@pytest.mark.parametrize("variant, words", [("bad_state", "'acc_in' has size 2"),
                                            ("bad_names", "unexpected input acc_in")])
def test_contract_that_the_graph_contradicts(cr, c_toy_models, variant, words):
    with pytest.raises(cr.CRuntimeError) as exc:
        cr.CRuntime(c_toy_models[variant])
    assert _status(exc) == "EVAEDGE_ERR_CONTRACT" and words in str(exc.value)


def test_missing_metadata_keys_are_named(cr, tmp_path):
    from fixtures.c_toy import build_toy, toy_metadata

    meta = toy_metadata(64, 96)
    del meta["tau_us"], meta["params"]
    path = tmp_path / "partial.onnx"
    path.write_bytes(build_toy(64, 96, meta))
    with pytest.raises(cr.CRuntimeError) as exc:
        cr.CRuntime(path)
    assert "metadata is missing tau_us, params" in str(exc.value)


def test_null_handles_and_arguments(cr, c_toy_models):
    lib = cr.load_library()
    handle = C.c_void_p()
    frame, used = cr._Frame(), C.c_size_t()
    flow = np.zeros(10, np.float32)
    assert lib.evaedge_runtime_create(None, None, C.byref(handle)) == 1
    assert lib.evaedge_runtime_create(str(c_toy_models["fixed"]).encode(), None, None) == 1
    assert lib.evaedge_runtime_info(None, None) == 1
    assert lib.evaedge_stream_create(None, None, C.byref(handle)) == 1
    assert handle.value is None  # *out is cleared on failure
    assert lib.evaedge_stream_push(None, None, C.byref(used), C.byref(frame), flow.ctypes.data, 10) == 1
    assert "NULL stream" in lib.evaedge_last_error().decode()
    assert lib.evaedge_stream_flush(None, C.byref(frame), flow.ctypes.data, 10) == 1
    assert lib.evaedge_stream_reset(None, None) == 1
    assert lib.evaedge_uvg_create(None, C.byref(handle)) == 1
    for destroy in (lib.evaedge_stream_destroy, lib.evaedge_runtime_destroy, lib.evaedge_uvg_destroy):
        destroy(None)  # NULL is fine
    assert lib.evaedge_status_name(4) == b"EVAEDGE_ERR_CONTRACT"


def test_stream_argument_errors(cr, c_toy_models):
    with cr.CRuntime(c_toy_models["dynamic"]) as rt:
        with pytest.raises(cr.CRuntimeError, match="dynamic model needs the sensor"):
            cr.CFlowStream(rt)
    with cr.CRuntime(c_toy_models["fixed"]) as rt:
        with pytest.raises(cr.CRuntimeError, match="fixed-size model is 64x96"):
            cr.CFlowStream(rt, height=100, width=96)
        stream = cr.CFlowStream(rt)  # a fixed model's size by default
        assert stream.flow_shape == (2, 64, 96)
        lib, frame, used = cr.load_library(), cr._Frame(), C.c_size_t()
        small = np.zeros(2 * 64 * 96 - 1, np.float32)
        ev = cr._EventArrays(np.zeros(1), np.zeros(1), np.zeros(1), np.zeros(1)).at(0)
        st = lib.evaedge_stream_push(stream._h, C.byref(ev), C.byref(used), C.byref(frame),
                                     small.ctypes.data, small.size)
        assert lib.evaedge_status_name(st) == b"EVAEDGE_ERR_BUFFER"
        with pytest.raises(cr.CRuntimeError) as exc:
            stream.push([96], [0], [1000], [1])
        assert _status(exc) == "EVAEDGE_ERR_EVENTS" and "outside the 96x64 sensor" in str(exc.value)
        stream.close()


def test_backwards_time_can_be_an_error(cr, c_toy_models):
    with cr.CRuntime(c_toy_models["fixed"]) as rt:
        stream = cr.CFlowStream(rt, backwards="error")
        stream.push([1, 2], [1, 2], [10_000, 12_000], [1, 0])
        with pytest.raises(cr.CRuntimeError, match="goes backwards"):
            stream.push([3], [3], [11_000], [1])
        stream.close()


def test_last_error_is_per_thread(cr, tmp_path):
    lib = cr.load_library()
    with pytest.raises(cr.CRuntimeError):
        cr.CRuntime(tmp_path / "main-thread.onnx")
    seen = {}

    def other():
        seen["before"] = lib.evaedge_last_error().decode()
        lib.evaedge_runtime_create(str(tmp_path / "other-thread.onnx").encode(), None,
                                   C.byref(C.c_void_p()))
        seen["after"] = lib.evaedge_last_error().decode()

    worker = threading.Thread(target=other)
    worker.start()
    worker.join()
    assert seen["before"] == "" and "other-thread.onnx" in seen["after"]
    assert "main-thread.onnx" in lib.evaedge_last_error().decode()


def test_runtime_info(cr, c_toy_models):
    with cr.CRuntime(c_toy_models["dynamic"]) as rt:
        info = rt.info
    assert (info["height"], info["width"], info["size_multiple"]) == (0, 0, 32)
    assert (info["tau_us"], info["bins_per_window"], info["num_states"]) == (5000, 5, 2)
    assert (info["normalization"], info["preset"]) == ("bin", "c-toy")


# -- UVG: bit for bit as evaedge.uvg ---------------------------------------------------------------

@pytest.mark.parametrize("normalize", ["bin", "none"])
@pytest.mark.parametrize("tau_us, chunk, span_us", [(5000, 997, 200_000), (5000, 40_000, 200_000),
                                                    (7, 1500, 6_000), (1_000_000, 4096, 3_000_000)])
def test_uvg_bins_equal_python(cr, normalize, tau_us, chunk, span_us):
    """Same bins for any chunking; with tau above 32767 us every sum takes the exact side path."""
    h, w, t0 = 30, 50, 1_000_000
    early = min(2 * tau_us, 3_000)  # events before t0: bin 0's support, and before every support
    x, y, t, p = toy_events(3, 40_000, h, w, t0 - early, span_us)
    py_bins = _push_all(UVGStream(t0, tau_us, h, w, normalize), (x, y, t, p), chunk)
    c_bins = _push_all(cr.CUVGStream(t0, tau_us, h, w, normalize), (x, y, t, p), chunk)
    assert [tb for tb, _ in c_bins] == [tb for tb, _ in py_bins] and len(py_bins) > 0
    for (_, a), (_, b) in zip(py_bins, c_bins):
        np.testing.assert_array_equal(b, a)


def test_uvg_polarity_bytes_and_hot_pixels(cr):
    """Any p > 0 is ON; a few pixels take most events, so int16 sums overflow to the side path."""
    rng = np.random.default_rng(4)
    n, h, w = 30_000, 16, 24
    t = np.sort(rng.integers(0, 60_000, n))
    hot = rng.random(n) < 0.7
    x = np.where(hot, rng.integers(0, 2, n), rng.integers(0, w, n)).astype(np.uint16)
    y = np.where(hot, rng.integers(0, 2, n), rng.integers(0, h, n)).astype(np.uint16)
    p = rng.integers(0, 256, n).astype(np.uint8)
    for normalize in ("bin", "none"):
        a = _push_all(UVGStream(0, 5000, h, w, normalize), (x, y, t, p), 3000)
        b = _push_all(cr.CUVGStream(0, 5000, h, w, normalize), (x, y, t, p), 3000)
        assert len(a) == len(b) == 12
        for (_, u), (_, v) in zip(a, b):
            np.testing.assert_array_equal(v, u)
    assert np.abs(a[3][1]).max() > 32767 / 5000  # the hot pixels did leave int16


def test_uvg_bins_equal_python_at_640x480(cr):
    """The benchmark's size (prefetching loop, huge-page accumulators), with a hot 3x3 patch."""
    rng = np.random.default_rng(9)
    n, h, w = 300_000, 480, 640
    t = np.sort(rng.integers(0, 30_000, n))
    hot = rng.random(n) < 0.2
    x = np.where(hot, rng.integers(300, 303, n), rng.integers(0, w, n)).astype(np.uint16)
    y = np.where(hot, rng.integers(200, 203, n), rng.integers(0, h, n)).astype(np.uint16)
    p = rng.integers(0, 2, n).astype(np.uint8)
    a = _push_all(UVGStream(0, 5000, h, w), (x, y, t, p), 65_536)
    b = _push_all(cr.CUVGStream(0, 5000, h, w), (x, y, t, p), 65_536)
    assert [tb for tb, _ in b] == [ta for ta, _ in a] and len(a) == 6
    for (_, u), (_, v) in zip(a, b):
        np.testing.assert_array_equal(v, u)


def _dense_events(n, h, w, span_us, seed):
    """n events over span_us: half uniform (every pixel gets some), half in Gaussian clusters (sums of
    very different sizes, int16 overflows), so the normalisation sums run over ~H·W varied values."""
    rng = np.random.default_rng(seed)
    t = np.sort(rng.integers(0, span_us, n))
    centres = rng.integers(0, (w, h), size=(40, 2))
    pick = rng.integers(0, len(centres), n)
    cx, cy = (centres[pick] + rng.normal(0, 25, (n, 2))).T
    clustered = rng.random(n) < 0.5
    x = np.where(clustered, np.clip(cx, 0, w - 1), rng.integers(0, w, n)).astype(np.uint16)
    y = np.where(clustered, np.clip(cy, 0, h - 1), rng.integers(0, h, n)).astype(np.uint16)
    return x, y, t, rng.integers(0, 2, n).astype(np.uint8)


@pytest.mark.slow
def test_dense_480x640_bins_and_flows_equal_python(cr, tiny_onnx_dynamic):
    """Millions of events in three dense 480x640 bins: the 64-lane normalisation sums of
    evaedge.uvg and runtime/src/uvg.c agree bit for bit (at small sizes any order is exact), and so
    do the flows of the two streams on those bins."""
    h, w, tau = 480, 640, 5000
    events = _dense_events(3_000_000, h, w, 4 * tau, seed=16)
    py_bins = _push_all(UVGStream(0, tau, h, w), events, 1 << 20)
    c_bins = _push_all(cr.CUVGStream(0, tau, h, w), events, 1 << 20)
    assert [tb for tb, _ in c_bins] == [tb for tb, _ in py_bins] and len(py_bins) == 4
    for (_, a), (_, b) in zip(py_bins, c_bins):
        assert np.count_nonzero(a) > 0.75 * h * w  # dense: the sums run over most pixels
        np.testing.assert_array_equal(b, a)
    py = FlowStream(Runtime(tiny_onnx_dynamic, threads=2), 0, h, w, bins=3)
    with cr.CRuntime(tiny_onnx_dynamic, threads=2) as rt:
        c = cr.CFlowStream(rt, 0, h, w, bins=3)
        py_frames, c_frames = _push_all(py, events, 1 << 20), _push_all(c, events, 1 << 20)
        c.close()
    assert [(f.t_us, f.window_start_us) for f in c_frames] == [(f.t_us, f.window_start_us) for f in py_frames]
    assert len(py_frames) == 3
    for a, b in zip(py_frames, c_frames):
        np.testing.assert_array_equal(b.flow, a.flow)


def test_uvg_advance_to_and_late_events(cr):
    py, c = UVGStream(0, 1000, 8, 8), cr.CUVGStream(0, 1000, 8, 8)
    ev = ([1, 2, 3], [1, 2, 3], [100, 700, 900], [1, 0, 1])
    assert len(py.push(*ev)) == len(c.push(*ev)) == 0
    a, b = py.advance_to(4000), c.advance_to(4000)
    assert [t for t, _ in b] == [t for t, _ in a] == [0, 1000, 2000, 3000]
    for (_, u), (_, v) in zip(a, b):
        np.testing.assert_array_equal(v, u)
    with pytest.raises(cr.CRuntimeError, match="arrived after bin 3 was emitted"):
        c.push([1], [1], [3500], [1])


# -- UVG: the sparse emission (bins with few events) gives the dense one's bins ---------------------

def _sparse_mix_events(h, w, seed, tau=5000):
    """Bins of every kind, in time order: silent ones, a few events, hot pixels past int16 (the
    side buffer) whose terms cancel to zero, ON/OFF pairs that cancel in one bin or in both, and
    dense stretches (above one event per pixel: the dense path), next to sparse ones."""
    rng = np.random.default_rng(seed)
    parts = []

    def add(x, y, t, p):
        parts.append((np.asarray(x, np.int64), np.asarray(y, np.int64), np.asarray(t, np.int64),
                      np.asarray(p, np.int64)))

    n_px = h * w
    for j in range(40):
        t_j, kind = j * tau, j % 8
        if kind == 0:  # silent
            continue
        if kind == 1:  # a few events, random pixels
            k = int(rng.integers(1, 30))
            add(rng.integers(0, w, k), rng.integers(0, h, k), t_j + rng.integers(0, tau, k), rng.integers(0, 2, k))
        elif kind == 2:  # a hot pixel: 12 ON then 12 OFF at one time: past int16, then back to 0
            x0, y0, r = int(rng.integers(0, w)), int(rng.integers(0, h)), int(rng.integers(0, tau))
            add([x0] * 24, [y0] * 24, [t_j + r] * 24, [1] * 12 + [0] * 12)
            k = 50  # and some others, one of them hot for good (a non-zero side-buffer sum)
            add(np.r_[rng.integers(0, w, k), [w - 1] * 9], np.r_[rng.integers(0, h, k), [h - 1] * 9],
                t_j + np.r_[rng.integers(0, tau, k), [1] * 9], np.r_[rng.integers(0, 2, k), [1] * 9])
        elif kind == 3:  # ON/OFF pairs at one time: cancel in bins j and j+1
            k = 40
            x, y, r = rng.integers(0, w, k), rng.integers(0, h, k), rng.integers(0, tau, k)
            add(np.r_[x, x], np.r_[y, y], t_j + np.r_[r, r], np.r_[np.ones(k), np.zeros(k)])
        elif kind == 4:  # ON at r in period j, OFF at tau - r in period j+1: bin j+1 cancels only
            k = 40
            x, y, r = rng.integers(0, w, k), rng.integers(0, h, k), rng.integers(1, tau, k)
            add(x, y, t_j + r, np.ones(k))
            add(x, y, t_j + tau + (tau - r), np.zeros(k))
        elif kind == 5:  # dense: 1.2 events per pixel (the dense path), hot ones included
            k = n_px * 6 // 5
            add(rng.integers(0, w, k), rng.integers(0, h, k), t_j + rng.integers(0, tau, k), rng.integers(0, 2, k))
        elif kind == 6:  # half as many: bin j (with period j - 1's) dense, bin j + 1 sparse
            k = n_px // 2 + int(rng.integers(-2, 3))
            add(rng.integers(0, w, k), rng.integers(0, h, k), t_j + rng.integers(0, tau, k), rng.integers(0, 2, k))
        else:  # the last column and row, and pixel 0 (the bitmaps' first and last words)
            add([0, w - 1, w - 1, 0, w // 2], [0, h - 1, 0, h - 1, h // 2], t_j + np.array([0, 1, 2, 3, tau - 1]),
                [1, 0, 1, 1, 0])
    x, y, t, p = (np.concatenate(c) for c in zip(*parts))
    order = np.argsort(t, kind="stable")
    return x[order].astype(np.uint16), y[order].astype(np.uint16), t[order], p[order].astype(np.uint8)


def _assert_same_bins(a, b):
    assert [tb for tb, _ in b] == [ta for ta, _ in a] and len(a) > 0
    for (_, u), (_, v) in zip(a, b):
        assert v.dtype == np.float32 and v.shape == u.shape
        np.testing.assert_array_equal(v, u)


@pytest.mark.parametrize("sparse_max", ["", "-1", "1000000000"])  # default, always dense, always sparse
@pytest.mark.parametrize("normalize", ["bin", "none"])
def test_uvg_sparse_and_dense_bins_equal_python_at_346x260(cr, monkeypatch, normalize, sparse_max):
    """346x260 (a width that is no multiple of 8 or 64) with bins of every kind; whichever path
    emits a bin (EVAEDGE_UVG_SPARSE_MAX forces one), it is numpy's bin. Chunks of 997 events
    (bins one by one: handed-out arrays reused) and one push of all (fresh zeroed arrays)."""
    monkeypatch.setenv("EVAEDGE_UVG_SPARSE_MAX", sparse_max)
    from evaedge.native.uvg_native import NativeUVGStream

    h, w = 260, 346
    events = _sparse_mix_events(h, w, seed=21)
    ref = _push_all(UVGStream(0, 5000, h, w, normalize), events, 997)
    assert any(not b.any() for _, b in ref) and sum(np.count_nonzero(b) > h * w // 4 for _, b in ref) >= 5
    for chunk in (997, len(events[2])):
        _assert_same_bins(ref, _push_all(cr.CUVGStream(0, 5000, h, w, normalize), events, chunk))
    _assert_same_bins(ref, _push_all(NativeUVGStream(0, 5000, h, w, normalize), events, 4096))


@pytest.mark.parametrize("sparse_max", ["-1", "1000000000"])
def test_uvg_forced_paths_on_dense_bins_with_inexact_sums(cr, monkeypatch, sparse_max):
    """Dense bins through either path (forced), with sums of very different sizes: their 64-lane
    double sums round, so the lanes' order shows in the normalised bins (small sparse bins are
    exact in any order)."""
    monkeypatch.setenv("EVAEDGE_UVG_SPARSE_MAX", sparse_max)
    h, w, tau = 260, 346, 5000
    events = _dense_events(600_000, h, w, 3 * tau, seed=3)
    a = _push_all(UVGStream(0, tau, h, w), events, 1 << 18)
    b = _push_all(cr.CUVGStream(0, tau, h, w), events, 1 << 18)
    _assert_same_bins(a, b)


@pytest.mark.parametrize("sparse_max", ["", "-1"])  # the sparse path (by default), the dense one
def test_uvg_lane_order_shows_in_a_sparse_bin(cr, monkeypatch, sparse_max):
    """A sparse bin whose mean's lane sums round: two hot pixels at +-1024 (tau = 1 s: values with
    bits down to 2^-43) among 5000 pixels at 1e-6, where v - mean is a few ulps of the mean: any
    other order of the 64-lane sums gives other bins. The sparse path and the dense one agree."""
    monkeypatch.setenv("EVAEDGE_UVG_SPARSE_MAX", sparse_max)
    h, w, tau = 260, 346, 1_000_000
    rng = np.random.default_rng(12)
    pix = rng.choice(np.arange(2, h * w), 5000, replace=False)
    x = np.r_[[0] * 1024, [1] * 1024, pix % w].astype(np.uint16)
    y = np.r_[[0] * 2048, pix // w].astype(np.uint16)
    t = np.r_[[tau] * 2048, [2 * tau - 1] * 5000, [3 * tau]].astype(np.int64)
    x, y = np.r_[x, [5]].astype(np.uint16), np.r_[y, [5]].astype(np.uint16)
    p = np.r_[[1] * 1024, [0] * 1024, [1] * 5001].astype(np.uint8)
    a = _push_all(UVGStream(0, tau, h, w), (x, y, t, p), 4000)
    b = _push_all(cr.CUVGStream(0, tau, h, w), (x, y, t, p), 4000)
    _assert_same_bins(a, b)
    assert np.count_nonzero(b[1][1]) == 5002


def test_uvg_sparse_cancelled_sums_are_zeros_not_normalised(cr):
    """A pixel whose terms cancel (also after leaving int16) is a zero: not counted in the mean."""
    h, w = 20, 36
    x = [3] * 24 + [5, 7]
    y = [2] * 24 + [4, 9]
    t = [1000] * 24 + [1500, 2500]
    p = [1] * 12 + [0] * 12 + [1, 0]
    a = _push_all(UVGStream(0, 5000, h, w), (x, y, t, p), 100)
    b = _push_all(cr.CUVGStream(0, 5000, h, w), (x, y, t, p), 100)
    _assert_same_bins(a, b)
    assert b[0][1][2, 3] == 0 and np.count_nonzero(b[0][1]) == 2


def test_uvg_handed_out_bins_are_never_overwritten(cr):
    """Bins (and views of them) that are still held keep their values while later bins are built;
    the ones let go are reused."""
    h, w = 260, 346
    events = _sparse_mix_events(h, w, seed=5)
    ref = _push_all(UVGStream(0, 5000, h, w), events, 2000)
    c = cr.CUVGStream(0, 5000, h, w)
    x, y, t, p = events
    kept, views, ids = {}, {}, set()
    for sl in _chunks(len(t), 2000):
        for k, (t_j, b) in enumerate(c.push(x[sl], y[sl], t[sl], p[sl])):
            ids.add(id(b))
            j = t_j // 5000
            if j % 3 == 0:
                kept[j] = b
            elif j % 3 == 1:
                views[j] = b[1:, ::2]  # only a view: the array must not be reused either
    for j, b in kept.items():
        np.testing.assert_array_equal(b, ref[j][1])
    for j, v in views.items():
        np.testing.assert_array_equal(v, ref[j][1][1:, ::2])
    assert len(ids) < len(ref)  # some arrays were reused


def test_native_uvg_unsorted_pushes_and_late_events_as_python(cr):
    """NativeUVGStream sorts a push as UVGStream does, and refuses a late event the same way."""
    from evaedge.native.uvg_native import NativeUVGStream

    h, w = 260, 346
    x, y, t, p = _sparse_mix_events(h, w, seed=8)
    rng = np.random.default_rng(1)
    for sl in _chunks(len(t), 3000):  # shuffle within each push
        perm = sl.start + rng.permutation(len(t[sl]))
        x[sl], y[sl], t[sl], p[sl] = x[perm], y[perm], t[perm], p[perm]
    py, c = UVGStream(0, 5000, h, w), NativeUVGStream(0, 5000, h, w)
    _assert_same_bins(_push_all(py, (x, y, t, p), 3000), _push_all(c, (x, y, t, p), 3000))
    py, c = UVGStream(0, 1000, 8, 8), NativeUVGStream(0, 1000, 8, 8)
    for s in (py, c):
        s.push([1, 2], [1, 2], [100, 2500], [1, 0])
        with pytest.raises(ValueError, match="arrived after bin 1 was emitted"):
            s.push([3, 3], [3, 3], [3000, 900], [1, 1])


def test_uvg_set_zeroed_bins_argument(cr):
    with pytest.raises(cr.CRuntimeError) as e:
        cr._check(cr.load_library().evaedge_uvg_set_zeroed_bins(None, 1))
    assert _status(e) == "EVAEDGE_ERR_ARGUMENT"


def test_events_summarize_arguments(cr):
    lib = cr.load_library()
    for events, out in ((None, cr._EventsSummary()), (cr._EventsStruct(None, None, None, None, 3), None),
                        (cr._EventsStruct(None, None, None, None, 3), cr._EventsSummary())):
        with pytest.raises(cr.CRuntimeError) as e:
            cr._check(lib.evaedge_events_summarize(events and cr.C.byref(events), 8, 8,
                                                   out and cr.C.byref(out)))
        assert _status(e) == "EVAEDGE_ERR_ARGUMENT"


def test_stream_sparse_bins_with_padding_match_python(cr, c_toy_models):
    """The C stream emits sparse bins into its padded model input (a row stride): 50x70 padded to
    64x96, few events per bin and a silent stretch; flows as FlowStream's on numpy's bins."""
    h, w = 50, 70
    x, y, t, p = toy_events(7, 6000, h, w, 1_000_000, 300_000)
    t = t.copy()
    t[3000:] += 40_000  # silent bins in between
    path = c_toy_models["dynamic"]
    py = FlowStream(Runtime(path, threads=1), None, h, w, uvg_builder="numpy")
    with cr.CRuntime(path, threads=1) as rt:
        c = cr.CFlowStream(rt, None, h, w)
        _compare_frames(_push_all(py, (x, y, t, p), 700), _push_all(c, (x, y, t, p), 700))
        c.close()


# -- the stream: the flows of evaedge.runtime.FlowStream -------------------------------------------

def _compare_frames(py_frames, c_frames):
    assert len(c_frames) == len(py_frames) > 0
    worst = 0.0
    for a, b in zip(py_frames, c_frames):
        assert (b.t_us, b.window_start_us, b.bin_index) == (a.t_us, a.window_start_us, a.bin_index)
        worst = max(worst, float(np.abs(b.flow - a.flow).max()))
    assert worst <= PARITY_ATOL
    return worst


def _toy_events_with_jumps(h, w):
    x, y, t, p = toy_events(1, 40_000, h, w, 1_000_000, 200_000)
    t = t.copy()
    t[12_000:] -= 50_000  # backwards: a new segment
    t[16_000:] += 300_000  # a gap longer than a window: another
    return x, y, t, p


def test_stream_matches_python_on_toy_with_padding_and_jumps(cr, c_toy_models):
    """50x70 sensor on a dynamic model (padded to 64x96); a backwards jump and a long gap."""
    h, w = 50, 70
    events = _toy_events_with_jumps(h, w)
    path = c_toy_models["dynamic"]
    py = FlowStream(Runtime(path, threads=1), None, h, w)
    with cr.CRuntime(path, threads=1) as rt:
        c = cr.CFlowStream(rt, None, h, w)
        _compare_frames(_push_all(py, events, 2500), _push_all(c, events, 2500))
        c.close()


def test_accept_next_gives_the_push_frames(cr, c_toy_models):
    """evaedge_stream_accept + evaedge_stream_next: the very frames of the push loop."""
    h, w = 50, 70
    events = _toy_events_with_jumps(h, w)
    with cr.CRuntime(c_toy_models["dynamic"], threads=1) as rt:
        with cr.CFlowStream(rt, None, h, w) as a, cr.CFlowStream(rt, None, h, w) as b:
            pushed, accepted = _push_all(a, events, 2500), _accept_all(b, events, 2500)
    assert len(pushed) > 10
    assert [(f.t_us, f.window_start_us, f.bin_index) for f in accepted] == \
        [(f.t_us, f.window_start_us, f.bin_index) for f in pushed]
    assert all(np.array_equal(f.flow, g.flow) for f, g in zip(accepted, pushed))


def test_accept_next_errors_and_reset(cr, c_toy_models):
    lib = cr.load_library()
    assert lib.evaedge_status_name(cr.NO_FRAME) == b"EVAEDGE_NO_FRAME"
    frame, flow = cr._Frame(), np.zeros(10, np.float32)
    assert lib.evaedge_stream_next(None, C.byref(frame), flow.ctypes.data, 10) == 1
    assert lib.evaedge_stream_accept(None, None) == 1
    x, y, t, p = toy_events(2, 20_000, 64, 96, 1_000_000, 100_000)
    with cr.CRuntime(c_toy_models["fixed"], threads=1) as rt, cr.CFlowStream(rt) as stream:
        assert stream.next() is None  # nothing accepted yet
        stream.accept(x, y, t, p)
        first = stream.next()
        assert first is not None
        with pytest.raises(cr.CRuntimeError, match="not taken yet") as exc:
            stream.accept(x[:1], y[:1], t[:1], p[:1])
        assert _status(exc) == "EVAEDGE_ERR_ARGUMENT"
        assert stream.next() is not None  # the first chunk goes on
        stream.reset()
        assert stream.next() is None  # reset forgets the accepted events
        stream.accept(np.array([5, 96]), np.array([5, 5]), np.array([0, 1]) + t[-1], np.array([1, 1]))
        with pytest.raises(cr.CRuntimeError) as exc:
            stream.next()
        assert _status(exc) == "EVAEDGE_ERR_EVENTS" and "outside the 96x64 sensor" in str(exc.value)
        assert stream.next() is None  # the rest of a failing chunk is dropped


def test_window_chaining_gives_the_toy_models_known_flows(cr, toy_onnx_dynamic):
    """The other toy graph's flow is (sum of the window's bins, bins since its start): checks the
    chaining without the Python runtime."""
    from fixtures.toy_onnx import TOY_BINS, expected_toy_flows

    h, w, t0, tau = 32, 64, 0, 5000
    x, y, t, p = toy_events(5, 30_000, h, w, t0, 16 * tau)
    bins = [b for _, b in _push_all(UVGStream(t0, tau, h, w), (x, y, t, p), 5000)]
    with cr.CRuntime(toy_onnx_dynamic, threads=1) as rt:
        c = cr.CFlowStream(rt, t0, h, w)
        frames = _push_all(c, (x, y, t, p), 5000)
        c.close()
    expected = expected_toy_flows(np.stack(bins), TOY_BINS)
    assert len(frames) == len(expected) == len(bins) - 1
    for f, (j, start, flow) in zip(frames, expected):
        assert (f.t_us, f.window_start_us) == (t0 + j * tau, t0 + start * tau)
        np.testing.assert_allclose(f.flow, flow, atol=1e-5)


def test_low_level_step_matches_runtime_step(cr, c_toy_models):
    rng = np.random.default_rng(0)
    path = c_toy_models["fixed"]
    rt = Runtime(path, threads=1)
    state = rt.initial_state()
    with cr.CRuntime(path, threads=1) as crt:
        stream = cr.CFlowStream(crt)
        for k in range(6):
            b = rng.standard_normal((64, 96)).astype(np.float32)
            flow, state = rt.step(b, state, reset=k in (0, 3))
            np.testing.assert_array_equal(stream.step(b, reset=k in (0, 3)), flow)
        stream.close()


def test_one_runtime_shared_by_threads(cr, c_toy_models):
    h, w = 40, 60
    events = toy_events(2, 20_000, h, w, 0, 100_000)
    with cr.CRuntime(c_toy_models["dynamic"], threads=1) as rt:
        alone = _push_all(cr.CFlowStream(rt, 0, h, w), events, 1000)
        results = [None] * 3

        def work(k):
            s = cr.CFlowStream(rt, 0, h, w)
            results[k] = _push_all(s, events, 777 + k)
            s.close()

        threads = [threading.Thread(target=work, args=(k,)) for k in range(3)]
        for th in threads:
            th.start()
        for th in threads:
            th.join()
    for frames in results:
        assert len(frames) == len(alone)
        for a, b in zip(alone, frames):
            np.testing.assert_array_equal(b.flow, a.flow)


# -- the real tiny model on a synthetic recording ------------------------------------------------

def _synth_events(synth_recording):
    from evaedge.events.dsec import DsecReader

    with DsecReader(synth_recording.events_path) as src:
        return src.read_all(), src.t_offset_us


def test_parity_with_python_on_synth_recording(cr, synth_recording, tiny_onnx):
    """The issue's check: same synth recording, same exported tiny model, flows within 1e-5."""
    ev, t0 = _synth_events(synth_recording)
    events = (ev.x, ev.y, ev.t_us, ev.p)
    py = FlowStream(Runtime(tiny_onnx, threads=2), t0, ev.height, ev.width)
    with cr.CRuntime(tiny_onnx, threads=2) as rt:
        c = cr.CFlowStream(rt, t0, ev.height, ev.width)
        worst = _compare_frames(_push_all(py, events, 4096), _push_all(c, events, 4096))
        c.close()
    print(f"C vs Python, tiny model on the synth recording: max |flow difference| {worst:.3g} px")


# -- the example program -------------------------------------------------------------------------

def _run_example(*args, timeout=120):
    return subprocess.run([str(BUILD / "run_events"), *map(str, args)], capture_output=True,
                          text=True, timeout=timeout)


def test_example_runs_on_tiny_model(cr, tmp_path, tiny_onnx, synth_recording):
    from evaedge.events.bindump import write_bindump

    ev, t0 = _synth_events(synth_recording)
    dump, out = tmp_path / "events.bin", tmp_path / "flows.bin"
    write_bindump(dump, ev)
    done = _run_example(tiny_onnx, dump, "-o", out, "--chunk", 5000, "--t0-us", t0, "--threads", 2)
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert any(line.startswith("latency_ms mean=") for line in lines)
    per_bin = [line for line in lines if line.startswith("bin ")]
    flows = cr.read_flow_dump(out)
    assert len(per_bin) == flows.flow.shape[0] > 0 and "step_ms=" in per_bin[0]
    py = _push_all(FlowStream(Runtime(tiny_onnx, threads=2), t0, ev.height, ev.width),
                   (ev.x, ev.y, ev.t_us, ev.p), 5000)
    assert flows.t_us.tolist() == [f.t_us for f in py]
    assert flows.window_start_us.tolist() == [f.window_start_us for f in py]
    assert np.abs(flows.flow - np.stack([f.flow for f in py])).max() <= PARITY_ATOL
    assert not (tmp_path / "flows.bin.tmp").exists()
    spun = tmp_path / "spun.bin"
    done = _run_example(tiny_onnx, dump, "-o", spun, "--chunk", 5000, "--t0-us", t0, "--threads", 2,
                        "--spin", "--quiet")
    assert done.returncode == 0, done.stderr
    assert np.array_equal(cr.read_flow_dump(spun).flow, flows.flow)  # spinning threads, same flows
    done = _run_example(tiny_onnx, dump, "-o", spun, "--chunk", 5000, "--t0-us", t0, "--threads", 2,
                        "--spin-step", "--quiet")
    assert done.returncode == 0, done.stderr
    assert np.array_equal(cr.read_flow_dump(spun).flow, flows.flow)


def test_example_realtime_replay_stays_live_and_exact(cr, tmp_path, toy_onnx):
    """run_events --realtime: the dump replayed at its own speed into a live stream; every frame is
    the toy's flow over exactly its window's bins (whatever was dropped), and the live line is
    printed."""
    from evaedge.events.bindump import write_bindump
    from evaedge.uvg import unified_voxel_grid
    from fixtures.events import make_random_events
    from fixtures.toy_onnx import TOY_TAU_US, assert_toy_frames_match_their_windows

    ev = make_random_events(6000, (64, 32), seed=7, t0_us=0, duration_us=300_000)
    dump, out = tmp_path / "events.bin", tmp_path / "flows.bin"
    write_bindump(dump, ev)
    done = _run_example(toy_onnx, dump, "-o", out, "--t0-us", 0, "--realtime", "--quiet")
    assert done.returncode == 0, done.stderr
    live = [line for line in done.stdout.splitlines() if line.startswith("live completion_to_flow_ms")]
    assert len(live) == 1, done.stdout
    fields = dict(f.split("=") for f in live[0].split()[2:])
    assert 0 <= float(fields["p50"]) <= float(fields["p99"]) <= float(fields["max"])
    flows = cr.read_flow_dump(out)
    n_bins = 300_000 // TOY_TAU_US + 1
    assert flows.flow.shape[0] + int(fields["dropped_bins"]) <= n_bins
    bins = unified_voxel_grid(ev.x, ev.y, ev.t_us, ev.p, t0_us=0, tau_us=TOY_TAU_US, bins=n_bins,
                              height=32, width=64)
    assert_toy_frames_match_their_windows(flows.t_us, flows.window_start_us, flows.flow, bins, 0)


def test_example_errors(cr, tmp_path, c_toy_models):
    bad = tmp_path / "bad.bin"
    bad.write_bytes(b"NOTADUMP" + bytes(16))
    out = tmp_path / "flows.bin"
    cases = [((c_toy_models["fixed"], tmp_path / "missing.bin"), 1, "cannot open"),
             ((c_toy_models["fixed"], bad, "-o", out), 1, "not an event dump"),
             ((tmp_path / "missing.onnx", bad), 1, "not an event dump"),
             ((c_toy_models["fixed"],), 2, "usage:")]
    for args, rc, words in cases:
        done = _run_example(*args)
        assert done.returncode == rc and words in done.stderr, (args, done.stderr)
        assert len(done.stderr.strip().splitlines()) == 1
    assert not out.exists() and not Path(str(out) + ".tmp").exists()


def test_example_reports_a_bad_model(cr, tmp_path, c_toy_models):
    from evaedge.events.array import EventArray
    from evaedge.events.bindump import write_bindump

    dump = tmp_path / "e.bin"
    write_bindump(dump, EventArray(np.array([1], np.uint16), np.array([1], np.uint16),
                                   np.array([5], np.int64), np.array([1], np.uint8), 96, 64))
    done = _run_example(c_toy_models["no_metadata"], dump, "-o", tmp_path / "f.bin")
    assert done.returncode == 1 and "not an evaedge step graph" in done.stderr
    assert os.listdir(tmp_path) == ["e.bin"]


def test_live_mode_drops_the_same_bins_as_python(cr, toy_onnx):
    """The C stream's live policy is FlowStream's: a late chunk drops to its newest bin, which
    starts a new window; on-time chunks step every bin; the same frames come out."""
    import time

    from fixtures.events import make_random_events

    h, w = 32, 64
    ev = make_random_events(6000, (w, h), seed=2, t0_us=0, duration_us=120_000)
    lag_s = [0.0]

    def clock(t_us):  # when the sensor delivered t_us: lag_s ago
        return time.perf_counter() - lag_s[0]

    py = FlowStream(Runtime(toy_onnx, threads=1), 0, h, w, live=True, clock=clock)
    with cr.CRuntime(toy_onnx, threads=1) as rt:
        c = cr.CFlowStream(rt, 0, h, w, live=True, clock=clock)
        py_frames, c_frames = [], []
        for t0, t1, lag in [(-5000, 30_000, 0.0), (30_000, 62_000, 1.0), (62_000, 120_000, 0.0)]:
            lag_s[0] = lag
            part = ev.time_slice(t0, t1)
            py_frames += py.push(part.x, part.y, part.t_us, part.p)
            c_frames += c.push(part.x, part.y, part.t_us, part.p)
        assert py.dropped_bins == c.dropped_bins == 6
        c.close()
    assert [f.window_start_us for f in c_frames][4:6] == [55_000, 55_000]  # the window from bin 11
    _compare_frames(py_frames, c_frames)


def test_live_mode_starts_a_window_at_the_newest_stale_bin_as_python(cr, toy_onnx):
    """No window open and the push's oldest bin τ stale (not late for the budget): C, like
    FlowStream, starts the window at the push's newest bin; then on-time bins are all stepped."""
    import time

    from fixtures.events import make_random_events

    h, w = 32, 64
    ev = make_random_events(6000, (w, h), seed=5, t0_us=0, duration_us=120_000)

    def clock(t_us):  # everything was delivered 10 ms ago (2 tau)
        return time.perf_counter() - 0.010

    py = FlowStream(Runtime(toy_onnx, threads=1), 0, h, w, live=True, latency_budget_s=1.0, clock=clock)
    with cr.CRuntime(toy_onnx, threads=1) as rt:
        c = cr.CFlowStream(rt, 0, h, w, live=True, latency_budget_s=1.0, clock=clock)
        py_frames, c_frames = [], []
        for t0, t1 in [(-5000, 30_000), (30_000, 62_000)]:
            part = ev.time_slice(t0, t1)
            py_frames += py.push(part.x, part.y, part.t_us, part.p)
            c_frames += c.push(part.x, part.y, part.t_us, part.p)
        assert py.dropped_bins == c.dropped_bins == 4  # bins 0..3: bin 4 starts the window
        c.close()
    assert [f.t_us for f in c_frames] == [5000 * k for k in range(5, 12)]
    assert c_frames[0].window_start_us == 20_000
    _compare_frames(py_frames, c_frames)
