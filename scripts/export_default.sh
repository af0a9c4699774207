#!/usr/bin/env bash
# Export the shipped default model into package data: models/evaflow-small-synth.pt (trained by
# `evaedge train`, see models/) -> evaedge/assets/default.onnx, dynamic H/W, fp32, parity-checked.
# Then print its contract and run the tests that hold the shipped file to its checkpoint.
#   ./scripts/export_default.sh [CKPT]
set -euo pipefail
cd "$(dirname "$0")/.."
ckpt=${1:-models/evaflow-small-synth.pt}
[ -f "$ckpt" ] || { echo "export_default.sh: $ckpt not found (train it first)" >&2; exit 1; }
[ -x .venv/bin/python ] && . .venv/bin/activate
nice -n 10 evaedge export "$ckpt" --dynamic -o evaedge/assets/default.onnx
evaedge inspect evaedge/assets/default.onnx | head -5
sha256sum "$ckpt" evaedge/assets/default.onnx
nice -n 10 python -m pytest -q tests/test_export.py -k "trained or shipped"
