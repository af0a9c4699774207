#!/usr/bin/env bash
# Reproduce the shipped default model models/evaflow-small-synth.pt:
# synth training data (mixed/curved/linear/rotation, several seeds and noise levels, 240×320,
# τ = 5 ms, 11 bins), a held-out validation seed, then `evaedge train --preset small`.
# Usage: scripts/train_default.sh [WORKDIR]   (default out/default; STEPS=20000 and
# TIME_LIMIT=2700s bound the run: whichever comes first; the LR schedule follows it)
# Two CPU cores: about 2 min of data generation and ~45 min of training.
set -euo pipefail
cd "$(dirname "$0")/.."
WORK=${1:-out/default}
STEPS=${STEPS:-20000}
TIME_LIMIT=${TIME_LIMIT:-2400s}  # the shared 2-core machine: train for a fixed time
mkdir -p "$WORK"

# name motion seed seconds noise_rate_hz contrast
RECORDINGS="
train_mixed_101 mixed 101 3 0.1 0.20
train_mixed_102 mixed 102 3 0.5 0.15
train_mixed_103 mixed 103 3 1.0 0.25
train_mixed_104 mixed 104 3 0.1 0.20
train_mixed_105 mixed 105 3 0.5 0.20
train_mixed_106 mixed 106 3 0.2 0.15
train_curved_111 curved 111 2 0.1 0.20
train_curved_112 curved 112 2 0.5 0.25
train_linear_121 linear 121 2 0.2 0.20
train_rotation_131 rotation 131 2 0.1 0.20
train_rotation_132 rotation 132 2 0.5 0.15
val_mixed_900 mixed 900 1 0.2 0.20
"
echo "$RECORDINGS" | grep -v '^$' | xargs -P 2 -L 1 sh -c '
  [ -f "$0/$1/flow_gt.h5" ] || python -c "
import sys
from evaedge.events.synth import synthesize
r = synthesize(sys.argv[1], seconds=float(sys.argv[4]), motion=sys.argv[2], seed=int(sys.argv[3]),
               noise_rate_hz=float(sys.argv[5]), contrast=float(sys.argv[6]),
               height=240, width=320, tau_us=5000, bins=11)
print(sys.argv[1], r.num_events, \"events\", round(r.wall_s, 1), \"s\")
" "$0/$1" "$2" "$3" "$4" "$5" "$6"' "$WORK"

TRAIN_DIRS=$(ls -d "$WORK"/train_*)
# shellcheck disable=SC2086
evaedge train $TRAIN_DIRS --preset small --steps "$STEPS" --batch 4 --crop 96x128 --lr 5e-4 --time-limit "$TIME_LIMIT" \
  --all-bins-loss --ckpt-every 250 --val "$WORK/val_mixed_900" --threads 2 \
  --out "$WORK/evaflow-small-synth-train.pt" --resume
# ship the weights without the optimizer state
python -c "from evaedge.models.checkpoint import strip_checkpoint as s; import sys; s(sys.argv[1], sys.argv[2])" \
  "$WORK/evaflow-small-synth-train.pt" models/evaflow-small-synth.pt
ls -l models/evaflow-small-synth.pt
