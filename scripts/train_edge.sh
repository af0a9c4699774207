#!/usr/bin/env bash
# Reproduce models/evaflow-edge-synth.pt (preset `edge`, docs/edge.md) and evaedge/assets/edge.onnx.
# Data: the synth recordings of scripts/train_default.sh (stage 1 + randomised), made by it into
# DATA (default out/default), plus any other train_* dirs there (the shared run also had `shake`
# recordings); validation on val_mixed_900. One training, one torch thread (the shipped model was
# trained on a shared 2-core machine beside other work), on a fixed time budget: the LR schedule
# follows the clock.
# Usage: scripts/train_edge.sh [DATA] [WORK]
#   (TIME_LIMIT, default 1920s: what the shipped model had; THREADS, default 1)
set -euo pipefail
cd "$(dirname "$0")/.."
DATA=${1:-out/default}
WORK=${2:-out/edge}
TIME_LIMIT=${TIME_LIMIT:-1920s}
THREADS=${THREADS:-1}
mkdir -p "$WORK"
[ -d "$DATA/val_mixed_900" ] || { echo "no $DATA/val_mixed_900: run scripts/train_default.sh first" >&2; exit 1; }
# shellcheck disable=SC2046
evaedge train $(ls -d "$DATA"/train_*) --preset edge --steps 100000 --threads "$THREADS" --batch 4 \
  --crop 96x128 --lr 5e-4 --all-bins-loss --ckpt-every 250 --val "$DATA/val_mixed_900" \
  --time-limit "$TIME_LIMIT" --out "$WORK/edge-train.pt" --resume
python -c "import sys; from evaedge.models.checkpoint import strip_checkpoint; strip_checkpoint(*sys.argv[1:])" \
  "$WORK/edge-train.pt" models/evaflow-edge-synth.pt
evaedge export models/evaflow-edge-synth.pt --dynamic -o evaedge/assets/edge.onnx
python benchmarks/eval_default_model.py models/evaflow-edge-synth.pt --sets mixed_1000 --work "$WORK/eval"
