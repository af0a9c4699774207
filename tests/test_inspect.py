"""`evaedge inspect`: prints the contract with onnxruntime alone; refuses what is not a step graph."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from typer.testing import CliRunner

from evaedge.cli import app
from evaedge.contract import METADATA_KEYS, Contract

onnx = pytest.importorskip("onnx")


def _inspect(*args):
    result = CliRunner().invoke(app, ["inspect", *map(str, args)])
    return result.exit_code, result.output


def test_prints_inputs_outputs_states_and_metadata(tiny_onnx):
    code, text = _inspect(tiny_onnx)
    assert code == 0, text
    meta = onnx.load(str(tiny_onnx)).metadata_props
    contract = Contract.from_metadata({p.key: p.value for p in meta})
    assert "size      64x96" in text and "preset tiny" in text
    assert "    bin" in text and "float [1,1,64,96]" in text and "float [1,2,64,96]" in text
    for name, shape in zip(contract.state_names, contract.state_shapes):
        dims = "[" + shape + "]"
        assert f"{name}_in" in text and f"{name}_out" in text and f"    {name}" in text
        assert text.count(dims) >= 3  # input, output and the states list
    for key in METADATA_KEYS:
        assert f"    {key} = " in text


def test_dynamic_model_shows_symbolic_dims(tiny_onnx_dynamic):
    code, text = _inspect(tiny_onnx_dynamic)
    assert code == 0, text
    assert "size      dynamic (any multiple of 32)" in text
    assert "float [1,1,H,W]" in text and "[1,8,H/8,W/8]" in text


def test_json_output(tiny_onnx_dynamic):
    code, text = _inspect(tiny_onnx_dynamic, "--json")
    info = json.loads(text)
    assert code == 0 and info["size"] == "dynamic"
    assert list(info["inputs"])[:2] == ["bin", "reset"] and info["inputs"]["bin"]["shape"] == [1, 1, "H", "W"]
    assert set(info["states"]) == set(info["metadata"]["state_names"].split(","))


def test_inspect_does_not_import_torch(tiny_onnx):
    code = ("import sys\nfrom typer.testing import CliRunner\nfrom evaedge.cli import app\n"
            f"r = CliRunner().invoke(app, ['inspect', {str(tiny_onnx)!r}])\n"
            "print(r.exit_code, 'torch' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split()[-2:] == ["0", "False"], out.stderr


def _plain_onnx(path):
    from onnx import TensorProto, helper

    graph = helper.make_graph([helper.make_node("Relu", ["x"], ["y"])], "g",
                              [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1])],
                              [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1])])
    # an explicit released opset: make_model stamps the onnx package's newest, which onnxruntime
    # may not load yet (onnx 1.24 stamps 29, onnxruntime 1.32 takes <= 28)
    onnx.save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)]), str(path))
    return path


def _renamed_step_graph(path):
    from fixtures.toy_onnx import save_toy_model

    return save_toy_model(path, 32, 64, rename={"acc_in": "accumulator"})


@pytest.mark.parametrize("make, message", [
    (_plain_onnx, "not an evaedge step graph"),
    (lambda p: p.write_bytes(b"\x08\x07garbage" * 50) and p, "not a loadable ONNX model"),
    (_renamed_step_graph, "graph I/O does not match its contract"),
    (lambda p: p, "no such model file"),
])
def test_refuses_other_files_with_one_line(tmp_path, make, message):
    path = tmp_path / "model.onnx"
    make(path)
    code, text = _inspect(path)
    assert code == 1 and message in text and str(path) in text, text
    assert len(text.strip().splitlines()) == 1 and "Traceback" not in text
