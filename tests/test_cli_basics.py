"""The command line as a user meets it: --version, -h everywhere, synth's defaults lining up with the
default model, eval's warning on unmatched frames, `evaedge models` without torch."""

import json
import subprocess
import sys

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from evaedge import __version__
from evaedge.cli import COMMANDS, app
from evaedge.errors import EvaedgeError
from evaedge.io.flowio import write_flow_file
from evaedge.onnx.metadata import default_window, read_metadata_props
from evaedge.runtime import Runtime, default_model_path

runner = CliRunner()


# -- --version, -h -------------------------------------------------------------------------------

@pytest.mark.parametrize("flag", ["--version", "-V"])
def test_version(flag):
    result = runner.invoke(app, [flag])
    assert result.exit_code == 0 and result.output.strip() == f"evaedge {__version__}"


@pytest.mark.parametrize("command", [None] + [name for name, _, _ in COMMANDS])
def test_short_help_on_every_command(command):
    args = ([command] if command else []) + ["-h"]
    short, long = runner.invoke(app, args), runner.invoke(app, args[:-1] + ["--help"])
    assert short.exit_code == 0, short.output
    assert "Usage: " in short.output and short.output == long.output


# -- the ONNX metadata without onnxruntime --------------------------------------------------------

def test_metadata_reader_agrees_with_onnxruntime(tmp_path):
    import onnxruntime as ort

    from fixtures.toy_onnx import save_toy_model

    toy = save_toy_model(tmp_path / "toy.onnx", 32, 32)
    for path in (default_model_path(), toy):
        expected = ort.InferenceSession(str(path)).get_modelmeta().custom_metadata_map
        assert read_metadata_props(path) == dict(expected)


def test_metadata_reader_refuses_a_cut_or_foreign_file(tmp_path):
    data = default_model_path().read_bytes()
    cut = tmp_path / "cut.onnx"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(EvaedgeError, match="cut.onnx: not an ONNX model"):
        read_metadata_props(cut)
    text = tmp_path / "notes.onnx"
    text.write_bytes(b"\xff" * 16)
    with pytest.raises(EvaedgeError, match="notes.onnx: not an ONNX model"):
        read_metadata_props(text)


# -- synth -> run -> eval lines up with the defaults -----------------------------------------------

def test_synth_defaults_are_the_default_models_window(tmp_path):
    contract = Runtime(default_model_path()).contract
    assert default_window() == (contract.tau_us, contract.bins_per_window)
    result = runner.invoke(app, ["synth", str(tmp_path / "rec"), "--seconds", "0.1", "--height", "32",
                                 "--width", "48"])
    assert result.exit_code == 0, result.output
    with h5py.File(tmp_path / "rec" / "flow_gt.h5") as f:
        assert int(f.attrs["tau_us"]) == contract.tau_us
        assert int(f.attrs["bins_per_window"]) == contract.bins_per_window


@pytest.mark.slow
def test_quick_start_synth_run_eval_matches_every_frame(tmp_path):
    rec, flows = tmp_path / "rec", tmp_path / "flows.h5"
    assert runner.invoke(app, ["synth", str(rec), "--seconds", "0.1", "--height", "48", "--width", "64",
                               "--motion", "curved", "--seed", "3"]).exit_code == 0
    ran = runner.invoke(app, ["run", str(rec / "events.h5"), "-o", str(flows)])
    assert ran.exit_code == 0, ran.output
    evaluated = runner.invoke(app, ["eval", str(flows), str(rec / "flow_gt.h5"), "--strict"])
    assert evaluated.exit_code == 0, evaluated.output
    assert "warning" not in evaluated.output
    assert "(unmatched: 0 in flows, 0 in gt)" in evaluated.output


# -- eval says so when frames do not match --------------------------------------------------------

def _flows(path, bins: int, windows: int = 2, tau_us: int = 5000, t0_us: int = 0):
    """Frames at every bin centre of `windows` chained windows of `bins` bins (zero flow)."""
    t, ws = [], []
    for w in range(windows):
        start = t0_us + w * (bins - 1) * tau_us
        for j in range(bins):
            t.append(start + j * tau_us)
            ws.append(start)
    flow = np.zeros((len(t), 2, 8, 8), np.float32)
    valid = np.ones((len(t), 8, 8), bool)
    write_flow_file(path, flow, t, ws, {"tau_us": tau_us, "bins_per_window": bins}, valid=valid)
    return path


def test_eval_warns_on_unmatched_frames_and_strict_fails(tmp_path):
    gt, flows = _flows(tmp_path / "gt.h5", bins=21, windows=1), _flows(tmp_path / "flows.h5", bins=11)
    result = runner.invoke(app, ["eval", str(flows), str(gt)])
    assert result.exit_code == 0, result.output
    warnings = [line for line in result.stderr.splitlines() if line.startswith("warning: ")]
    assert len(warnings) == 1, result.stderr
    assert "10 of 20 flow frames and 10 of 20 ground-truth frames have no match" in warnings[0]
    assert "11 bins per window" in warnings[0] and "21 bins per window" in warnings[0]
    strict = runner.invoke(app, ["eval", str(flows), str(gt), "--strict", "--json", str(tmp_path / "r.json")])
    assert strict.exit_code == 1 and "warning: " in strict.stderr
    assert json.loads((tmp_path / "r.json").read_text())["unmatched_gt"] == 10


def test_eval_is_quiet_when_everything_matches(tmp_path):
    gt, flows = _flows(tmp_path / "gt.h5", bins=11), _flows(tmp_path / "flows.h5", bins=11)
    result = runner.invoke(app, ["eval", str(flows), str(gt), "--strict"])
    assert result.exit_code == 0 and "warning" not in result.output


def test_eval_without_any_match_is_an_error_naming_both_layouts(tmp_path):
    gt = _flows(tmp_path / "gt.h5", bins=11, tau_us=5000)
    flows = _flows(tmp_path / "flows.h5", bins=11, tau_us=3000, t0_us=1000)
    result = runner.invoke(app, ["eval", str(flows), str(gt)])
    assert result.exit_code == 1
    assert result.stderr.startswith("error: ") and len(result.stderr.strip().splitlines()) == 1
    assert "tau_us 3000" in result.stderr and "tau_us 5000" in result.stderr


# -- models ---------------------------------------------------------------------------------------

def test_models_reads_the_shipped_figures_without_torch():
    from evaedge.commands.models import PRESET_TABLE

    code = ("import sys\nfrom evaedge.cli import main\nsys.argv = ['evaedge', 'models', '--json']\n"
            "try:\n    main()\nexcept SystemExit:\n    pass\n"
            "print('torch' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    *table, torch_loaded = out.stdout.strip().splitlines()
    assert torch_loaded == "False", out.stderr
    assert json.loads("\n".join(table)) == json.loads(PRESET_TABLE.read_text())["presets"]


def test_models_table_is_a_clear_error_when_missing(tmp_path, monkeypatch):
    from evaedge.commands import models

    monkeypatch.setattr(models, "PRESET_TABLE", tmp_path / "presets.json")
    result = runner.invoke(app, ["models"])
    assert result.exit_code == 1 and "scripts/measure_presets.py" in result.stderr


def _shipped_rows() -> dict:
    from evaedge.commands.models import PRESET_TABLE

    return {row["preset"]: row for row in json.loads(PRESET_TABLE.read_text())["presets"]}


@pytest.mark.torch
def test_shipped_figures_cover_every_preset():
    pytest.importorskip("torch")
    from evaedge.models import PRESETS

    assert list(_shipped_rows()) == list(PRESETS), "rerun: python scripts/measure_presets.py"


@pytest.mark.torch
@pytest.mark.parametrize("preset", ["tiny", "small", pytest.param("dsec", marks=pytest.mark.slow)])
def test_shipped_figures_equal_a_fresh_measurement(preset):
    pytest.importorskip("torch")
    from evaedge.models.preset_figures import measure_preset

    assert _shipped_rows()[preset] == measure_preset(preset), "rerun: python scripts/measure_presets.py"
