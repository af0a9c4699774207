#!/usr/bin/env bash
# Does supervising every bin (--all-bins-loss, synth only) help over the paper's final-flow loss?
# Two `small` runs with the same data, seed, schedule and wall-time budget, then
# benchmarks/eval_default_model.py on both (unseen seeds). Needs the data of scripts/train_default.sh.
# Usage: benchmarks/all_bins_loss_ablation.sh [WORKDIR] (default out/default; TIME_LIMIT=360s)
set -euo pipefail
cd "$(dirname "$0")/.."
WORK=${1:-out/default}
TIME_LIMIT=${TIME_LIMIT:-360s}
TRAIN_DIRS=$(ls -d "$WORK"/train_*)
for mode in final all; do
  flag=""; [ "$mode" = all ] && flag="--all-bins-loss"
  # shellcheck disable=SC2086
  evaedge train $TRAIN_DIRS --preset small --steps 20000 --batch 4 --crop 96x128 --lr 8e-4 \
    --time-limit "$TIME_LIMIT" --ckpt-every 100000 --threads 2 $flag \
    --out "$WORK/ablation_$mode.pt"
done
for mode in final all; do
  echo "== loss on: $mode"
  python benchmarks/eval_default_model.py "$WORK/ablation_$mode.pt" --work out/eval
done
