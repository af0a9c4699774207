#!/usr/bin/env bash
# Reproduce models/evaflow-edge-synth.pt (preset `edge`, docs/edge.md) and evaedge/assets/edge.onnx.
# Data: the stage-1, randomised (rand_201-216) and slow (slow_301-308) synth recordings of scripts/train_default.sh (mixed/curved/linear/rotation,
# 240×320, τ = 5 ms, 11 bins), made by it into DATA (default out/default); validation on
# val_mixed_900. The edge preset shares the default model's encoder widths: training starts from
# the default model's encoder (--init-encoder; every other weight fresh, the encoder trained too),
# on a fixed time budget (the LR schedule follows the clock), as the shipped model was.
# Usage: scripts/train_edge.sh [DATA] [WORK]
#   (TIME_LIMIT, leg 1, default 4500s; LEG2_TIME_LIMIT 5700s, LEG3_TIME_LIMIT 1200s, LEG4_TIME_LIMIT
#   5400s, LEG5_TIME_LIMIT 4800s, LEG6_TIME_LIMIT 4200s, LEG7_TIME_LIMIT 4200s, LEG8_TIME_LIMIT 4200s; THREADS, leg 1, default 2)
set -euo pipefail
cd "$(dirname "$0")/.."
DATA=${1:-out/default}
WORK=${2:-out/edge}
TIME_LIMIT=${TIME_LIMIT:-4500s}
THREADS=${THREADS:-2}
mkdir -p "$WORK"
[ -d "$DATA/val_mixed_900" ] || { echo "no $DATA/val_mixed_900: run scripts/train_default.sh first" >&2; exit 1; }
# stage-1 recordings only: the shake, randomised and slow ones of the default's later stages
# kept the loss flat from scratch (docs/edge.md)
TRAIN_DIRS=$(ls -d "$DATA"/train_* | grep -E "train_(mixed|curved|linear|rotation)_")
# legs 1-5 on 96x128 crops (batch 4), leg 6 on 192x256 (batch 2)
BASE="--preset edge --steps 100000 --all-bins-loss --ckpt-every 250 --val $DATA/val_mixed_900"
COMMON="$BASE --batch 4 --crop 96x128"
LARGE="$BASE --batch 2 --crop 192x256"
# leg 1: stage-1 recordings, from the default model's encoder
# shellcheck disable=SC2086
evaedge train $TRAIN_DIRS $COMMON --threads "$THREADS" --lr 5e-4 \
  --init-encoder models/evaflow-small-synth.pt --time-limit "$TIME_LIMIT" \
  --out "$WORK/edge-train.pt" --resume
# leg 2: + the randomised recordings (one thread trained faster than two here)
RAND_DIRS=$(ls -d "$DATA"/train_rand_20[1-4])
# shellcheck disable=SC2086
evaedge train $TRAIN_DIRS $RAND_DIRS $COMMON --threads 1 --lr 3e-4 --init "$WORK/edge-train.pt" \
  --time-limit "${LEG2_TIME_LIMIT:-5700s}" --out "$WORK/edge-leg2.pt" --resume
# leg 3: + still-camera recordings (slow objects): less invented flow on still backgrounds
SLOW_DIRS=$(ls -d "$DATA"/train_slow_30[1-8])
# shellcheck disable=SC2086
evaedge train $TRAIN_DIRS $RAND_DIRS $SLOW_DIRS $COMMON --threads 1 --lr 1.5e-4 \
  --init "$WORK/edge-leg2.pt" --time-limit "${LEG3_TIME_LIMIT:-1200s}" --out "$WORK/edge-leg3.pt" --resume
# leg 4: + the randomised 205-216 (train_default.sh makes 201-220), lr 1e-4 (its final checkpoint
# beat --keep-best's pick by val_mixed_900 alone on three validation recordings: the card)
RAND4_DIRS=$(ls -d "$DATA"/train_rand_2* | grep -E "train_rand_2(0[1-9]|1[0-6])$")
# shellcheck disable=SC2086
evaedge train $TRAIN_DIRS $RAND4_DIRS $SLOW_DIRS $COMMON --threads 1 --lr 1e-4 \
  --init "$WORK/edge-leg3.pt" --time-limit "${LEG4_TIME_LIMIT:-5400s}" --out "$WORK/edge-leg4.pt" --resume
# leg 5: the same recordings, lr 5e-5, validated on all three validation recordings; --keep-best's
# pick ships (lower final EPE than the last checkpoint on each of the three: the card)
VAL3="--val $DATA/val_rand_950 --val $DATA/val_slow_960"
# shellcheck disable=SC2086
evaedge train $TRAIN_DIRS $RAND4_DIRS $SLOW_DIRS $COMMON $VAL3 --keep-best --threads 1 --lr 5e-5 \
  --init "$WORK/edge-leg4.pt" --time-limit "${LEG5_TIME_LIMIT:-4800s}" --out "$WORK/edge-leg5.pt" --resume
# leg 6: the same recordings on 192x256 crops (more context for the pixels without events),
# from leg 5's pick; --keep-best's pick ships (the card)
# shellcheck disable=SC2086
evaedge train $TRAIN_DIRS $RAND4_DIRS $SLOW_DIRS $LARGE $VAL3 --keep-best --threads 1 --lr 5e-5 \
  --init "$WORK/edge-leg5.best.pt" --time-limit "${LEG6_TIME_LIMIT:-4200s}" --out "$WORK/edge-leg6.pt" --resume
# leg 7: the same run, distilled: targets half ground truth, half the default model's full-frame
# flows (--distill); its last checkpoint ships (lower final EPE than --keep-best's pick on three
# fresh mixed recordings: the card)
# shellcheck disable=SC2086
evaedge train $TRAIN_DIRS $RAND4_DIRS $SLOW_DIRS $LARGE $VAL3 --keep-best --threads 1 --lr 5e-5 \
  --init "$WORK/edge-leg6.best.pt" --distill models/evaflow-small-synth.pt --distill-weight 0.5 \
  --time-limit "${LEG7_TIME_LIMIT:-4200s}" --out "$WORK/edge-leg7.pt" --resume
# leg 8: leg 7 continued at lr 3e-5, distilled the same way; its last checkpoint ships (lower final
# EPE than --keep-best's pick and than a 224x320-crop sibling on three fresh mixed recordings: the card)
# shellcheck disable=SC2086
evaedge train $TRAIN_DIRS $RAND4_DIRS $SLOW_DIRS $LARGE $VAL3 --keep-best --threads 1 --lr 3e-5 \
  --init "$WORK/edge-leg7.pt" --distill models/evaflow-small-synth.pt --distill-weight 0.5 \
  --time-limit "${LEG8_TIME_LIMIT:-4200s}" --out "$WORK/edge-leg8.pt" --resume
python -c "import sys; from evaedge.models.checkpoint import strip_checkpoint; strip_checkpoint(*sys.argv[1:])" \
  "$WORK/edge-leg8.pt" models/evaflow-edge-synth.pt
evaedge export models/evaflow-edge-synth.pt --dynamic -o evaedge/assets/edge.onnx
python benchmarks/eval_default_model.py models/evaflow-edge-synth.pt --sets mixed_1000 objects_slow_1005 \
  shake_1006 --work "$WORK/eval"
