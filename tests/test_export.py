"""`evaedge export`: contract I/O and metadata, parity (fixed, dynamic, trained), MACs, int8, errors."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")
onnx = pytest.importorskip("onnx")
ort = pytest.importorskip("onnxruntime")

from typer.testing import CliRunner  # noqa: E402

from evaedge.cli import app  # noqa: E402
from evaedge.contract import METADATA_KEYS, Contract, state_input_name, state_output_name  # noqa: E402
from evaedge.errors import EvaedgeError  # noqa: E402
from evaedge.onnx.macs import count_graph_macs  # noqa: E402

pytestmark = pytest.mark.torch
REPO = Path(__file__).resolve().parent.parent
TRAINED_CKPT = REPO / "models" / "evaflow-small-synth.pt"
DEFAULT_ONNX = REPO / "evaedge" / "assets" / "default.onnx"


def _session(path):
    return ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])


def _meta(path) -> dict:
    return _session(path).get_modelmeta().custom_metadata_map


def _torch_steps(model, bins, resets):
    """Flows of model.step in torch (the reference path that parity.py does not use)."""
    state = model.initial_state(1, *bins.shape[1:])
    flows = []
    with torch.no_grad():
        for b, r in zip(bins, resets):
            flow, state = model.step(torch.from_numpy(b)[None, None], state, torch.tensor([r]))
            flows.append(flow[0].numpy())
    return np.stack(flows)


def _onnx_steps(path, model, bins, resets):
    """The same loop in onnxruntime, states sized from the torch model (not from the metadata)."""
    session = _session(path)
    names = [n for n, _ in model.state_spec()]
    state = {state_input_name(n): s.numpy() for n, s in zip(names, model.initial_state(1, *bins.shape[1:]))}
    outputs = ["flow"] + [state_output_name(n) for n in names]
    flows = []
    for b, r in zip(bins, resets):
        flow, *new = session.run(outputs, {"bin": b[None, None], "reset": np.array([r], np.float32), **state})
        state = {state_input_name(n): v for n, v in zip(names, new)}
        flows.append(flow[0])
    return np.stack(flows)


# --- contract ---------------------------------------------------------------------------------

def test_fixed_graph_has_contract_names_and_shapes(tiny_onnx, tiny_flow_model):
    session = _session(tiny_onnx)
    spec = [name for name, _ in tiny_flow_model.state_spec()]
    states = {n: tuple(s.shape) for n, s in zip(spec, tiny_flow_model.initial_state(1, 64, 96))}
    inputs = [(i.name, tuple(i.shape), i.type) for i in session.get_inputs()]
    outputs = [(o.name, tuple(o.shape), o.type) for o in session.get_outputs()]
    f32 = "tensor(float)"
    assert inputs == [("bin", (1, 1, 64, 96), f32), ("reset", (1,), f32)] + [
        (state_input_name(n), states[n], f32) for n in spec]
    assert outputs == [("flow", (1, 2, 64, 96), f32)] + [
        (state_output_name(n), states[n], f32) for n in spec]


def test_metadata_carries_the_whole_contract(tiny_onnx, tiny_flow_checkpoint, tiny_flow_model):
    from evaedge.models import count_params

    meta = _meta(tiny_onnx)
    assert set(METADATA_KEYS) <= set(meta)
    contract = Contract.from_metadata(meta, str(tiny_onnx))
    assert (contract.height, contract.width, contract.precision) == (64, 96, "fp32")
    assert contract.tau_us == tiny_flow_model.meta["tau_us"]
    assert contract.bins_per_window == tiny_flow_model.meta["bins"]
    assert contract.normalization == tiny_flow_model.meta["normalization"]
    assert contract.preset == "tiny" and contract.params == count_params(tiny_flow_model)
    assert contract.checkpoint_sha256 == hashlib.sha256(Path(tiny_flow_checkpoint).read_bytes()).hexdigest()
    assert contract.state_names == tuple(n for n, _ in tiny_flow_model.state_spec())
    for name, state in zip(contract.state_names, tiny_flow_model.initial_state(1, 64, 96)):
        assert contract.state_shape(name) == tuple(state.shape)
    assert contract.macs_resolution == "64x96" and contract.evaedge_version


def test_dynamic_graph_has_symbolic_dims(tiny_onnx_dynamic, tiny_flow_model):
    session = _session(tiny_onnx_dynamic)
    contract = Contract.from_metadata(_meta(tiny_onnx_dynamic))
    assert contract.dynamic
    assert contract.state_shapes == tuple(s.replace(" ", "") for _, s in tiny_flow_model.state_spec())
    shapes = {a.name: a.shape for a in session.get_inputs() + session.get_outputs()}
    assert shapes["bin"] == [1, 1, "H", "W"] and shapes["flow"] == [1, 2, "H", "W"]
    for name, spec in tiny_flow_model.state_spec():
        assert shapes[state_input_name(name)] == [int(d) if d.isdigit() else d for d in spec.split(",")]
    assert contract.macs_resolution == "64x96"  # dynamic: MACs at the training resolution


def test_graph_is_inference_only_and_simplified(tiny_onnx_report, tiny_onnx_dynamic_report):
    for report in (tiny_onnx_report, tiny_onnx_dynamic_report):
        ops = {n.op_type for n in onnx.load(str(report.path)).graph.node}
        assert not ops & {"Dropout", "BatchNormalization", "If", "Loop", "RandomNormal",
                          "RandomUniform", "RandomNormalLike", "RandomUniformLike"}
        assert "Softmax" not in ops  # exported as Exp/ReduceSum: onnxruntime's off-axis Softmax is slow
        assert report.nodes_after < report.nodes_before
        assert report.nodes_after == len(onnx.load(str(report.path)).graph.node)


def test_one_self_contained_file(tiny_onnx, tiny_onnx_dynamic):
    for path in (tiny_onnx, tiny_onnx_dynamic):
        model = onnx.load(str(path), load_external_data=False)
        assert not any(init.data_location == onnx.TensorProto.EXTERNAL for init in model.graph.initializer)
        assert sorted(p.name for p in Path(path).parent.iterdir()) == [Path(path).name]


# --- parity -----------------------------------------------------------------------------------

def test_export_reports_parity(tiny_onnx_report, tiny_onnx_dynamic_report):
    for report in (tiny_onnx_report, tiny_onnx_dynamic_report):
        assert report.parity and report.max_parity_px <= 1e-4
        assert all(p.bins >= 20 and p.windows >= 2 and p.mean_abs_flow_px > 0.5 for p in report.parity)
    assert len(tiny_onnx_dynamic_report.parity) == 2  # export size and a second size


def test_fixed_graph_matches_torch_steps_with_resets(tiny_onnx, tiny_flow_model):
    from evaedge.export.parity import random_bins

    bins = random_bins(12, 64, 96, seed=5)
    resets = np.array([1, 0, 0, 1, 0, 0, 0, 0, 1, 1, 0, 0], np.float32)  # includes reset twice in a row
    ours, ref = _onnx_steps(tiny_onnx, tiny_flow_model, bins, resets), _torch_steps(tiny_flow_model, bins, resets)
    assert np.abs(ours - ref).max() <= 1e-4 and np.abs(ref).mean() > 0.5


@pytest.mark.parametrize("size", [(96, 128), (32, 64)])
def test_dynamic_graph_runs_any_multiple_of_32(tiny_onnx_dynamic, tiny_flow_model, size):
    from evaedge.export.parity import check_parity

    report = check_parity(tiny_flow_model, tiny_onnx_dynamic, *size)
    assert report.max_abs_px <= 1e-4 and (report.height, report.width) == size
    assert report.mean_abs_flow_px > 0.5


def test_parity_failure_writes_nothing(tmp_path, tiny_flow_checkpoint, monkeypatch):
    from evaedge.export import export_step_graph, parity

    real = parity.torch_reference
    monkeypatch.setattr(parity, "torch_reference", lambda *a: real(*a) + 1e-3)
    out = tmp_path / "out" / "m.onnx"
    with pytest.raises(EvaedgeError, match=r"parity failed .* = 1\.0\d*e-03 px > 0\.0001 px"):
        export_step_graph(tiny_flow_checkpoint, out, height=64, width=96, simplifier="none")
    assert not out.exists() and list(out.parent.iterdir()) == []


def _synth_parity(model, path, contract, height, width):
    """Parity on real UVG bins (a synth recording): a trained model's flows on them are realistic."""
    from evaedge.export.calibration import synth_bins
    from evaedge.export.parity import check_parity, parity_bin_count

    bins = synth_bins(contract, parity_bin_count(contract.bins_per_window)[0], height, width)
    return check_parity(model, path, height, width, bins=bins)


@pytest.mark.slow
@pytest.mark.skipif(not TRAINED_CKPT.exists(), reason=f"{TRAINED_CKPT} not trained yet")
def test_parity_on_the_trained_checkpoint(tmp_path):
    from evaedge.export import export_step_graph
    from evaedge.models import load_checkpoint

    report = export_step_graph(TRAINED_CKPT, tmp_path / "trained.onnx")  # dynamic: the shipped file
    assert report.max_parity_px <= 1e-4
    real = _synth_parity(load_checkpoint(TRAINED_CKPT), report.path, report.contract,
                         report.height, report.width)
    assert real.max_abs_px <= 1e-4 and real.mean_abs_flow_px > 0.3


@pytest.mark.skipif(not (TRAINED_CKPT.exists() and DEFAULT_ONNX.exists()),
                    reason="the default model is not exported yet (scripts/export_default.sh)")
def test_shipped_default_model_matches_its_checkpoint():
    from evaedge.models import load_checkpoint

    contract = Contract.from_metadata(_meta(DEFAULT_ONNX), str(DEFAULT_ONNX))
    assert contract.dynamic and contract.precision == "fp32"
    assert contract.checkpoint_sha256 == hashlib.sha256(TRAINED_CKPT.read_bytes()).hexdigest()
    h, w = (int(v) for v in contract.macs_resolution.split("x"))
    real = _synth_parity(load_checkpoint(TRAINED_CKPT), DEFAULT_ONNX, contract, h, w)
    assert real.max_abs_px <= 1e-4 and real.mean_abs_flow_px > 0.3


# --- MACs -------------------------------------------------------------------------------------

def test_graph_macs_agree_with_pytorch(tiny_onnx, tiny_onnx_dynamic, tiny_flow_model):
    from evaedge.models import count_macs

    meta = _meta(tiny_onnx)
    fixed = count_graph_macs(tiny_onnx)
    assert int(meta["macs_per_step"]) == fixed.conv_macs
    assert abs(fixed.conv_macs / count_macs(tiny_flow_model, 64, 96) - 1) <= 0.02
    dynamic = count_graph_macs(tiny_onnx_dynamic, 128, 160)
    assert abs(dynamic.conv_macs / count_macs(tiny_flow_model, 128, 160) - 1) <= 0.02
    # bilinear upsampling is interpolation matmuls (layers.bilinear_upsample), sized from H/W in both
    assert fixed.count("Resize") == dynamic.count("Resize") == 0
    assert 0 < fixed.matmul_macs < dynamic.matmul_macs  # 64x96 vs 128x160: the matmuls grow with H/W


@pytest.mark.parametrize("preset", ["small", "dsec"])
def test_graph_macs_agree_for_presets(preset):
    """Unsimplified graphs of the bigger presets (at a small size: the count is structural)."""
    from evaedge.export.onnx_export import export_onnx
    from evaedge.export.wrapper import StepGraph
    from evaedge.models import EvaFlow, count_macs, get_preset

    model = EvaFlow(get_preset(preset)).eval()
    proto = export_onnx(StepGraph(model), 64, 96, dynamic=True)
    assert abs(count_graph_macs(proto, 96, 128).conv_macs / count_macs(model, 96, 128) - 1) <= 0.02


def test_runtime_shape_fallback_agrees_with_shape_inference(tiny_onnx_dynamic):
    from evaedge.onnx import macs as onnxmacs

    fixed = onnxmacs._fix_input_dims(onnx.load(str(tiny_onnx_dynamic)), 96, 128)
    static = onnxmacs._inferred_shapes(fixed)
    convs = [n.output[0] for n in fixed.graph.node if n.op_type == "Conv"]
    assert convs and onnxmacs._runtime_shapes(fixed, convs) == {c: static[c] for c in convs}


def test_graph_macs_refuses_a_wrong_size_for_a_fixed_graph(tiny_onnx):
    with pytest.raises(EvaedgeError, match="fixed at 64x96"):
        count_graph_macs(tiny_onnx, 128, 160)


# --- int8 -------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def tiny_int8(tmp_path_factory, tiny_flow_checkpoint):
    from evaedge.export import export_step_graph

    out = tmp_path_factory.mktemp("int8") / "tiny.int8.onnx"
    return export_step_graph(tiny_flow_checkpoint, out, height=64, width=96, precision="int8")


def test_int8_is_quantized_and_keeps_the_contract(tiny_int8, tiny_onnx):
    from evaedge.runtime import Runtime

    model = onnx.load(str(tiny_int8.path))
    ops = [n.op_type for n in model.graph.node]
    assert ops.count("QuantizeLinear") > 0 and ops.count("DequantizeLinear") > 0
    weights = {i.name for i in model.graph.initializer if i.data_type == onnx.TensorProto.INT8}
    assert weights  # int8 weights, uint8 activations (the pair onnxruntime fuses on x86)
    assert any(i.data_type == onnx.TensorProto.UINT8 for i in model.graph.initializer)
    rt = Runtime(tiny_int8.path, threads=1)
    assert rt.contract.precision == "int8"
    fp32 = Contract.from_metadata(_meta(tiny_onnx))
    assert rt.contract.state_shapes == fp32.state_shapes
    assert rt.contract.macs_per_step == fp32.macs_per_step


def test_int8_flow_error_is_bounded(tiny_int8):
    report = tiny_int8.int8
    assert report.calibration_bins >= 60
    # a random-weight 8-channel net is int8's worst case (measured: 13% of the flow's magnitude);
    # the accuracy that matters, against ground truth on the trained model, is tested below
    assert report.fp32_mean_flow_px > 0.3
    assert 0 < report.mean_error_px <= 0.25 * report.fp32_mean_flow_px
    assert 0 < report.last_error_px <= 0.50 * report.fp32_mean_flow_px
    assert report.fp32_ms > 0 and report.int8_ms > 0


def test_int8_calibrates_on_a_given_recording(tmp_path, tiny_flow_checkpoint):
    from evaedge.synth.recording import synthesize
    from evaedge.export import export_step_graph

    synthesize(tmp_path / "rec", seconds=0.4, height=48, width=80, seed=3, bins=5)  # padded to 64×96
    report = export_step_graph(tiny_flow_checkpoint, tmp_path / "m.onnx", height=64, width=96,
                               precision="int8", calibration=tmp_path / "rec" / "events.h5")
    assert report.int8.source.endswith("events.h5") and report.int8.calibration_bins >= 60
    assert report.int8.last_error_px <= 0.50 * report.int8.fp32_mean_flow_px


def test_int8_refuses_a_recording_too_short_to_calibrate(tmp_path, tiny_flow_checkpoint):
    from evaedge.synth.recording import synthesize
    from evaedge.export import export_step_graph

    synthesize(tmp_path / "rec", seconds=0.1, height=64, width=96, seed=3, bins=5)
    out = tmp_path / "m.onnx"
    with pytest.raises(EvaedgeError, match="too short to calibrate on"):
        export_step_graph(tiny_flow_checkpoint, out, height=64, width=96, precision="int8",
                          calibration=tmp_path / "rec" / "events.h5")
    assert not out.exists()


def _final_bin_epe(path, rec, contract, height, width) -> float:
    """Mean EPE against ground truth at the last bin of each window (the paper's metric)."""
    from evaedge.export.parity import rollout, window_resets
    from evaedge.runtime import Runtime
    from evaedge.evaluation.metrics import epe
    from evaedge.uvg import unified_voxel_grid

    n, ev, (rh, rw) = contract.bins_per_window, rec.events, rec.gt.flow.shape[2:]
    count = len(rec.gt.t_us) + 1
    bins = np.zeros((count, height, width), np.float32)
    bins[:, :rh, :rw] = unified_voxel_grid(ev.x, ev.y, ev.t_us, ev.p, t0_us=rec.config.t0_us,
                                           tau_us=contract.tau_us, bins=count, height=rh, width=rw)
    flows = rollout(Runtime(path), bins, window_resets(count, n))[1:, :, :rh, :rw]
    last = range(n - 2, count - 1, n - 1)
    return float(np.mean([epe(flows[i], rec.gt.flow[i], rec.gt.valid[i]) for i in last]))


@pytest.mark.slow
@pytest.mark.skipif(not TRAINED_CKPT.exists(), reason=f"{TRAINED_CKPT} not trained yet")
def test_int8_final_bin_epe_within_5_percent_of_fp32_on_the_trained_model(tmp_path):
    from evaedge.synth.recording import generate
    from evaedge.export import export_step_graph
    from evaedge.export.quantize import quantize_step_graph

    fp32 = export_step_graph(TRAINED_CKPT, tmp_path / "m32.onnx")
    c, size = fp32.contract, (fp32.height, fp32.width)
    quantize_step_graph(fp32.path, tmp_path / "m8.onnx", c, *size, work_dir=tmp_path)
    h, w = (int(v) for v in c.extra["training_resolution"].split("x"))
    rec = generate(seconds=0.5, height=h, width=w, seed=4242, motion="mixed", tau_us=c.tau_us,
                   bins=c.bins_per_window)  # a seed the model never saw
    epe32, epe8 = (_final_bin_epe(tmp_path / f, rec, c, *size) for f in ("m32.onnx", "m8.onnx"))
    assert epe8 <= 1.05 * epe32, (epe8, epe32)


# --- CLI and errors ---------------------------------------------------------------------------

def _export_cli(*args):
    result = CliRunner().invoke(app, ["export", *map(str, args)])
    return result.exit_code, result.output


def test_cli_export_prints_contract_parity_nodes_and_macs(tmp_path, tiny_flow_checkpoint):
    out = tmp_path / "m.onnx"
    code, text = _export_cli(tiny_flow_checkpoint, "-o", out, "--no-simplify")
    assert code == 0, text
    assert out.exists() and Contract.from_metadata(_meta(out)).height == 64
    assert "parity 64x96: max |onnx - torch|" in text and "MMAC in 19 convs" in text
    nodes = len(onnx.load(str(out)).graph.node)
    assert f"{nodes} nodes traced" in text and "not simplified" in text
    assert "bins of tau 5000 us" in text


def _bad_checkpoints(tmp_path) -> list[tuple[str, Path]]:
    foreign = tmp_path / "foreign.pt"
    torch.save({"state_dict": {"w": torch.zeros(2)}}, foreign)
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(b"PK\x03\x04 this is not a checkpoint" * 10)
    return [("not an evaedge checkpoint", foreign), ("not an evaedge checkpoint", corrupt),
            ("no such", tmp_path / "missing.pt")]


def test_cli_refuses_bad_checkpoints_with_one_line(tmp_path):
    for message, ckpt in _bad_checkpoints(tmp_path):
        out = tmp_path / "out.onnx"
        code, text = _export_cli(ckpt, "-o", out)
        assert code == 1 and message in text and str(ckpt) in text, text
        assert len(text.strip().splitlines()) == 1 and "Traceback" not in text
        assert not out.exists()


@pytest.mark.parametrize("args, message", [
    (["--height", "100", "--width", "96"], "--height 100: the step graph needs a positive multiple of 32"),
    (["--width", "90"], "--width 90"),
    (["--opset", "15"], "--opset 15"),
])
def test_cli_refuses_bad_options(tmp_path, tiny_flow_checkpoint, args, message):
    out = tmp_path / "out.onnx"
    code, text = _export_cli(tiny_flow_checkpoint, "-o", out, *args)
    assert code == 1 and message in text and len(text.strip().splitlines()) == 1, text
    assert list(tmp_path.iterdir()) == []
