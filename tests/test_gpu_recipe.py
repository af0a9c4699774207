"""scripts/gpu_recipe.sh on the CPU with a tiny budget: the whole recipe (parallel synth, streaming
training, export, evaluation on unseen seeds) leaves its checkpoint and figures in one folder."""

import json
import os
import shutil
import subprocess
from pathlib import Path

import pytest

pytest.importorskip("torch")
pytest.importorskip("onnx")

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_gpu_recipe_runs_on_a_cpu_with_a_tiny_budget(tmp_path):
    if shutil.which("evaedge") is None:
        pytest.skip("the evaedge command is not on PATH")
    work = tmp_path / "recipe"
    env = {**os.environ, "RECORDINGS": "2", "SYNTH_SECONDS": "0.1", "HEIGHT": "64", "WIDTH": "96",
           "PRESET": "tiny", "BINS": "5", "BATCH": "2", "CROP": "32x64", "TIME_LIMIT": "600s",
           "STEPS": "4", "DEVICE": "cpu", "WORKERS": "1", "JOBS": "2", "VAL_SEEDS": "9001",
           "OMP_NUM_THREADS": "2"}
    done = subprocess.run(["bash", str(ROOT / "scripts" / "gpu_recipe.sh"), str(work)], env=env,
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    for name in ("model.pt", "model.best.pt", "model.onnx", "summary.md", "train.log"):
        assert (work / name).is_file(), name
    report = json.loads((work / "eval" / "val_9001.json").read_text())
    assert report["frames"] > 0 and report["overall"]["EPE"] >= 0
    assert any((work / "figures" / "val_9001").glob("*.png"))
    summary = (work / "summary.md").read_text()
    assert "| val_9001 |" in summary and "4 steps" in summary
