"""The runtime path (evaedge, cli, runtime, readers, UVG) must never import torch."""

import subprocess
import sys

RUNTIME_MODULES = ["evaedge", "evaedge.cli", "evaedge.runtime", "evaedge.events", "evaedge.uvg",
                   "evaedge.evaluation.metrics", "evaedge.contract", "evaedge.io.flowio"]


def test_runtime_path_does_not_import_torch():
    code = ("import importlib, sys\n"
            f"for m in {RUNTIME_MODULES!r}: importlib.import_module(m)\n"
            "print('torch' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False", out.stderr
