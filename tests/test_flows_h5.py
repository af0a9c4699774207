"""flows.h5 as other tools see it: plain h5py opens it (built-in gzip, no hdf5plugin), and
`run --store final --dtype float16` writes the window-final frames only, in half precision,
which `eval` still scores."""

import subprocess
import sys

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from evaedge.cli import app
from evaedge.errors import EvaedgeError
from evaedge.io.flowio import FlowWriter, read_flow_file
from evaedge.evaluation.metrics import evaluate_files

runner = CliRunner()

_PLAIN_READ = """
import sys, h5py
with h5py.File(sys.argv[1], "r") as f:
    flow, t_us, start_us = f["flow"][()], f["t_us"][()], f["window_start_us"][()]
    print(f["flow"].compression, flow.dtype, flow.shape, len(t_us), dict(f.attrs)["tau_us"])
assert "hdf5plugin" not in sys.modules
"""


def _attrs(bins=5, tau_us=1000):
    return {"tau_us": tau_us, "bins_per_window": bins}


def test_flows_file_opens_with_plain_h5py(tmp_path):
    path = tmp_path / "flows.h5"
    rng = np.random.default_rng(0)
    with FlowWriter(path, 24, 32, _attrs()) as w:
        for k in range(1, 5):
            w.append(rng.normal(size=(2, 24, 32)).astype(np.float32), k * 1000, 0)
    out = subprocess.run([sys.executable, "-c", _PLAIN_READ, str(path)], capture_output=True,
                         text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["gzip", "float32", "(4,", "2,", "24,", "32)", "4", "1000"]


@pytest.mark.parametrize("dtype", ["float32", "float16"])
def test_frames_deflated_by_the_writer_read_back_exactly(tmp_path, dtype, monkeypatch):
    """The writer stores each chunk itself (shuffle + deflate, ISA-L's): h5py's own filters read
    them back to the very values; with zlib level 1 the chunks are the bytes HDF5 itself writes."""
    import zlib

    from evaedge.io import flowio

    rng = np.random.default_rng(1)
    frames = rng.normal(scale=3, size=(3, 2, 12, 20)).astype(np.float32)
    with FlowWriter(tmp_path / "isal.h5", 12, 20, _attrs(), dtype=dtype) as w:
        for k, frame in enumerate(frames):
            w.append(frame[:, :, ::-1], 1000 * (k + 1), 0)  # a non-contiguous view too
    back = read_flow_file(tmp_path / "isal.h5")
    np.testing.assert_array_equal(back.flow, frames[:, :, :, ::-1].astype(dtype))
    monkeypatch.setattr(flowio, "_deflate", zlib)
    monkeypatch.setattr(flowio, "_DEFLATE_LEVEL", 1)
    with FlowWriter(tmp_path / "zlib.h5", 12, 20, _attrs(), dtype=dtype) as w:
        w.append(frames[0], 1000, 0)
    with h5py.File(tmp_path / "ref.h5", "w") as f:
        f.create_dataset("flow", data=frames[:1].astype(dtype), chunks=(1, 2, 12, 20), **flowio._COMPRESSION)
    with h5py.File(tmp_path / "zlib.h5") as a, h5py.File(tmp_path / "ref.h5") as b:
        assert a["flow"].id.read_direct_chunk((0, 0, 0, 0)) == b["flow"].id.read_direct_chunk((0, 0, 0, 0))
        assert a["flow"].compression == "gzip" and a["flow"].shuffle


def test_the_writer_thread_writes_what_inline_writing_does(tmp_path):
    rng = np.random.default_rng(2)
    frames = rng.normal(size=(9, 2, 10, 14)).astype(np.float32)
    for name, threaded in (("thread.h5", True), ("inline.h5", False)):
        with FlowWriter(tmp_path / name, 10, 14, _attrs(), threaded=threaded) as w:
            for k, frame in enumerate(frames.copy()):
                w.append(frame, 1000 * (k % 4 + 1), 4000 * (k // 4))
                frame[:] = -1  # the caller reuses its array: the queued copy is unchanged
    a, b = read_flow_file(tmp_path / "thread.h5"), read_flow_file(tmp_path / "inline.h5")
    assert np.array_equal(a.flow, frames) and np.array_equal(b.flow, frames)
    assert a.t_us.tolist() == b.t_us.tolist() and a.window_start_us.tolist() == b.window_start_us.tolist()


def test_an_error_on_the_writer_thread_reaches_the_caller_and_nothing_is_left(tmp_path, monkeypatch):
    from evaedge.io import flowio

    class FullDisk:
        @staticmethod
        def compress(data, level):
            raise OSError(28, "No space left on device")

    path = tmp_path / "flows.h5"
    path.write_bytes(b"an earlier run's flows")
    monkeypatch.setattr(flowio, "_deflate", FullDisk)
    w = FlowWriter(path, 4, 4, _attrs())
    w.append(np.zeros((2, 4, 4), np.float32), 1000, 0)
    with pytest.raises(OSError, match="No space left"):
        for _ in range(3 * flowio._QUEUE_FRAMES):  # the error surfaces by a later append ...
            w.append(np.zeros((2, 4, 4), np.float32), 1000, 0)
        w.close()  # ... or by close
    w.close(ok=False)
    assert path.read_bytes() == b"an earlier run's flows"
    assert list(tmp_path.iterdir()) == [path]  # no temporary file left


def test_a_frame_of_the_wrong_shape_is_refused(tmp_path):
    with pytest.raises(EvaedgeError, match="shape"):
        with FlowWriter(tmp_path / "f.h5", 8, 8, _attrs()) as w:
            w.append(np.zeros((2, 8, 9), np.float32), 1000, 0)
    assert not (tmp_path / "f.h5").exists()


def test_store_final_keeps_window_ends_and_bad_modes_fail(tmp_path):
    path = tmp_path / "f.h5"
    flow = np.ones((2, 8, 8), np.float32)
    with FlowWriter(path, 8, 8, _attrs(bins=3), store="final", dtype="float16") as w:
        for window in (0, 2000):
            for k in (1, 2):
                w.append(flow * k, window + k * 1000, window)
    back = read_flow_file(path)
    assert back.t_us.tolist() == [2000, 4000] and back.window_start_us.tolist() == [0, 2000]
    assert back.flow.dtype == np.float16 and np.all(back.flow == 2)
    assert back.attrs["store"] == "final"
    with pytest.raises(EvaedgeError, match="store must be one of"):
        FlowWriter(tmp_path / "g.h5", 8, 8, _attrs(), store="some")
    assert not (tmp_path / "g.h5").exists()


def test_run_store_final_float16_is_small_and_evaluates(tmp_path, toy_onnx_dynamic):
    from evaedge.synth.recording import synthesize

    rec = synthesize(tmp_path / "rec", seconds=0.1, height=64, width=96, seed=3, motion="linear",
                     tau_us=5000, bins=5)
    full, small = tmp_path / "full.h5", tmp_path / "small.h5"
    for out, extra in ((full, []), (small, ["--store", "final", "--dtype", "float16"])):
        result = runner.invoke(app, ["run", str(rec.events_path), "-m", str(toy_onnx_dynamic),
                                     "-o", str(out), "--threads", "1", *extra])
        assert result.exit_code == 0, result.output
    assert "5 stored (window-final)" in result.stdout
    a, b = read_flow_file(full), read_flow_file(small)
    final = a.bin_index == 4
    assert b.flow.dtype == np.float16 and len(b.t_us) == int(final.sum()) == 5
    np.testing.assert_array_equal(b.t_us, a.t_us[final])
    np.testing.assert_allclose(b.flow.astype(np.float32), a.flow[final], rtol=1e-3, atol=1e-3)
    with h5py.File(full) as f1, h5py.File(small) as f2:  # the flow datasets, headers aside
        ratio = f2["flow"].id.get_storage_size() / f1["flow"].id.get_storage_size()
    assert ratio < 0.2, ratio  # a quarter of the frames at half the bytes
    report = evaluate_files(small, rec.flow_path)
    assert report["frames"] == 5 and set(report["per_bin"]) == {4}


def test_the_documented_reading_example_runs(tmp_path):
    from pathlib import Path

    doc = (Path(__file__).resolve().parents[1] / "docs" / "flows-h5.md").read_text()
    snippet = doc.split("```python\n", 1)[1].split("```", 1)[0]
    assert len(snippet.strip().splitlines()) == 5
    with FlowWriter(tmp_path / "flows.h5", 6, 8, _attrs()) as w:
        w.append(np.full((2, 6, 8), 0.5, np.float32), 1000, 0)
    check = snippet + "\nassert dx.shape == (6, 8) and tau_us == 1000 and t_us.tolist() == [1000]\n"
    out = subprocess.run([sys.executable, "-c", check], cwd=tmp_path, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
