"""One regression test for each traceback / hang / crash / garbage the fuzzing of issue 33 found
(tests/fuzz/; the case that found it is named in each docstring)."""

import os
import subprocess
import sys

import numpy as np
import pytest

from evaedge.errors import EvaedgeError
from evaedge.events import open_events
from evaedge.io.flowbag import write_event_bag


def _libcaer_packet(width, height):
    x, y, p, ts = np.array([1, 2]), np.array([3, 4]), np.array([0, 1]), np.array([10, 20])
    data = (x.astype(np.uint32) << 17) | (y.astype(np.uint32) << 2) | (p.astype(np.uint32) << 1) | 1
    payload = np.stack([data, ts.astype(np.uint32)], 1).astype("<u4").tobytes()
    return dict(encoding="libcaer", events=payload, time_base=10**9, width=width, height=height,
                stamp_ns=0)


def test_bag_declaring_a_sensor_beyond_the_bound_is_refused(tmp_path):
    """rosbag case 161 (seed 0): `height=65535` in the first message's CDR opened as a 64×65535
    sensor; the size a bag's message declares is bounded like a header's."""
    bag = write_event_bag(tmp_path / "bag", [_libcaer_packet(64, 65535)])
    with pytest.raises(EvaedgeError, match=r"bag: sensor size 64x65535 from the message is outside"):
        open_events(bag)
    with open_events(write_event_bag(tmp_path / "ok", [_libcaer_packet(64, 8192)])) as src:
        assert (src.width, src.height) == (64, 8192)


def test_model_whose_tau_is_1us_is_refused(tmp_path):
    """onnx case 155 (seed 0): metadata `tau_us='1'` was accepted, and 60 ms of events became
    60,000 model steps (past the 20 s limit); τ below MIN_TAU_US (100 µs) is refused at load."""
    from typer.testing import CliRunner

    from evaedge.cli import app
    from evaedge.units import MIN_TAU_US
    from fixtures.toy_onnx import save_toy_model

    model = save_toy_model(tmp_path / "m.onnx", 32, 64, meta_overrides={"tau_us": 1})
    result = CliRunner().invoke(app, ["inspect", str(model)])
    assert result.exit_code == 1 and result.stderr.startswith(f"error: {model}: "), result.stderr
    assert f"{MIN_TAU_US} <= tau_us" in result.stderr
    assert CliRunner().invoke(app, ["inspect", str(save_toy_model(
        tmp_path / "ok.onnx", 32, 64, meta_overrides={"tau_us": MIN_TAU_US}))]).exit_code == 0


def _model_failing_at_run(path):
    """The toy graph with its flow output reshaped to a size it cannot have: it loads, and every
    step fails inside onnxruntime (as the edge model with a corrupt index tensor did)."""
    import onnx
    from onnx import TensorProto, helper

    from fixtures.toy_onnx import build_toy_model

    model = build_toy_model(32, 64)
    (concat,) = [n for n in model.graph.node if n.output[0] == "flow"]
    concat.output[0] = "flow_raw"
    model.graph.initializer.append(helper.make_tensor("bad_shape", TensorProto.INT64, [4], [1, 2, 32, 65]))
    model.graph.node.append(helper.make_node("Reshape", ["flow_raw", "bad_shape"], ["flow"]))
    onnx.save(model, str(path))
    return path


def test_model_failing_inside_onnxruntime_is_one_line(tmp_path):
    """onnx case 150 (seed 33): a corrupt index tensor of edge.onnx made GatherElements fail at
    the first step: onnxruntime's Fail escaped `run` as a traceback, after its own log line."""
    from evaedge.events.bindump import write_bindump
    from fuzz.seeds import random_events

    model = _model_failing_at_run(tmp_path / "m.onnx")
    events = tmp_path / "ev.bin"
    write_bindump(events, random_events(2000, (64, 32), seed=1, duration_us=40_000))
    result = subprocess.run([sys.executable, "-m", "evaedge.cli", "run", "--model", str(model),
                             str(events), "-o", str(tmp_path / "f.h5")], capture_output=True,
                            text=True, env=dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path)))
    assert result.returncode == 1, result.stderr
    assert result.stderr.strip().splitlines() == [result.stderr.strip()], result.stderr
    assert result.stderr.startswith(f"error: {model}: the model fails while running a step (")
    assert not (tmp_path / "f.h5").exists() and not list(tmp_path.glob(".*tmp-*"))


def _inspect(model):
    from typer.testing import CliRunner

    from evaedge.cli import app

    return CliRunner().invoke(app, ["inspect", str(model)])


@pytest.mark.parametrize("target", [b"zz-preset-zz", b"coarse_in"])  # metadata value, a graph name
def test_model_strings_that_are_not_utf8_are_refused(tmp_path, target):
    """onnx cases 225, 296, 344 (seed 33): 0xff bytes inside a metadata value or a graph name made
    onnxruntime's UnicodeDecodeError escape `inspect` and `run`."""
    from fixtures.toy_onnx import save_toy_model

    model = save_toy_model(tmp_path / "m.onnx", 32, 64, meta_overrides={"preset": "zz-preset-zz"})
    data = model.read_bytes()
    assert target in data
    model.write_bytes(data.replace(target, b"\xff" * len(target), 1))
    result = _inspect(model)
    assert result.exit_code == 1, (result.stderr, result.exception)
    assert result.stderr.strip() == f"error: {model}: metadata or graph names are not valid UTF-8 " \
                                    f"(corrupt model?)"


def test_model_metadata_with_a_nul_is_refused(tmp_path):
    """onnx case 361 (seed 33): a NUL inside checkpoint_sha256 loaded, and `run` then failed to
    store it as a flows.h5 attribute (h5py's ValueError, a traceback)."""
    from fixtures.toy_onnx import save_toy_model

    model = save_toy_model(tmp_path / "m.onnx", 32, 64,
                           meta_overrides={"checkpoint_sha256": "0" * 31 + "\0" + "0" * 32})
    result = _inspect(model)
    assert result.exit_code == 1, (result.stderr, result.exception)
    assert result.stderr.startswith(f"error: {model}: metadata 'checkpoint_sha256' holds a NUL")


def test_a_library_message_with_line_breaks_stays_one_line(tmp_path):
    """rosbag case 600 (seed 33): topics.offered_qos_profiles = '- {{:' made rosbags quote a
    multi-line YAML error; `convert` printed it over several lines."""
    import sqlite3

    from typer.testing import CliRunner

    from evaedge.cli import app

    folder = write_event_bag(tmp_path / "bag", [_libcaer_packet(64, 48)])
    (db3,) = folder.glob("*.db3")
    with sqlite3.connect(db3) as con:
        con.execute("UPDATE topics SET offered_qos_profiles = '- {{:'")
    result = CliRunner().invoke(app, ["convert", str(db3), str(tmp_path / "out.h5")])
    assert result.exit_code == 1, (result.stderr, result.exception)
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: {db3}: cannot open as a ROS 2 bag"), lines
    assert str(EvaedgeError("f: cannot read (HDF5:\n  time = now\r\n, file = x)")) == \
        "f: cannot read (HDF5: time = now , file = x)"
