#!/usr/bin/env bash
# Reproduce the shipped default model models/evaflow-small-synth.pt, in four stages:
# 1. synth training data (mixed/curved/linear/rotation, several seeds and noise levels, 240×320,
#    τ = 5 ms, 11 bins), a held-out validation seed, then `evaedge train --preset small`;
# 2. fine-tuning (`--init`) on those plus 20 domain-randomised recordings (`evaedge synth
#    --randomize`: still cameras with moving objects, hot pixels, noise up to 5 Hz/px, contrast
#    thresholds 0.1-0.45) — what real sensors look like;
# 3. fine-tuning on all of it plus 20 slow randomised recordings (12-70 px/s, i.e. ~1-3 px per
#    window, objects barely spinning: a person or a car seen by a still camera).
# 4. fine-tuning on all of it plus camera-shake recordings, with the self-supervised contrast loss
#    on real recordings (see below).
# The shipped model's stage 2 was stopped by hand at step 3250 (2,406 s of a 3,900 s schedule) to
# start stage 3; this script runs stage 2 on a 2,400 s schedule instead.
# Usage: scripts/train_default.sh [WORKDIR]   (default out/default; STEPS / TIME_LIMIT bound stage
# 1, FT_STEPS / FT_TIME_LIMIT stage 2, FT3_STEPS / FT3_TIME_LIMIT stage 3: whichever comes first;
# the LR schedule follows it)
# Two CPU cores: about 8 min of data generation, ~40 + 40 + 50 + 85 min of training.
set -euo pipefail
cd "$(dirname "$0")/.."
WORK=${1:-out/default}
STEPS=${STEPS:-20000}
TIME_LIMIT=${TIME_LIMIT:-2400s}  # a fixed training time, whatever the machine's speed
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
from evaedge.synth.recording import synthesize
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

# stage 2: domain-randomised recordings (name seed seconds), then fine-tuning on everything
FT_STEPS=${FT_STEPS:-20000}
FT_TIME_LIMIT=${FT_TIME_LIMIT:-2400s}
{ for s in $(seq 201 220); do echo "train_rand_$s $s 2"; done; echo "val_rand_950 950 1"; } |
  xargs -P 2 -L 1 sh -c '[ -f "$0/$1/flow_gt.h5" ] || evaedge synth "$0/$1" --randomize --seed "$2" \
    --seconds "$3" --bins 11 --height 240 --width 320 > /dev/null' "$WORK"
FT_DIRS=$(ls -d "$WORK"/train_*)
# shellcheck disable=SC2086
evaedge train $FT_DIRS --preset small --steps "$FT_STEPS" --batch 4 --crop 96x128 --lr 3e-4 \
  --time-limit "$FT_TIME_LIMIT" --all-bins-loss --ckpt-every 250 --val "$WORK/val_mixed_900" \
  --val "$WORK/val_rand_950" --threads 2 --init "$WORK/evaflow-small-synth-train.pt" \
  --out "$WORK/evaflow-small-synth-ft.pt" --resume

# stage 3: slow randomised recordings (name seed seconds motion speed_px_s), then everything
FT3_STEPS=${FT3_STEPS:-20000}
FT3_TIME_LIMIT=${FT3_TIME_LIMIT:-3000s}
speeds="12 20 30 45 70"
{ i=0; for s in $(seq 301 320); do
    case $((i % 10)) in 7|8) m=mixed ;; 9) m=curved ;; *) m=objects ;; esac
    echo "train_slow_$s $s 2 $m $(echo $speeds | cut -d' ' -f$((i % 5 + 1)))"; i=$((i + 1))
  done; echo "val_slow_960 960 1 objects 25"; } |
  xargs -P 2 -L 1 sh -c '[ -f "$0/$1/flow_gt.h5" ] || evaedge synth "$0/$1" --randomize --seed "$2" \
    --seconds "$3" --motion "$4" --speed "$5" --spin 0.25 --bins 11 --height 240 --width 320 \
    > /dev/null' "$WORK"
FT3_DIRS=$(ls -d "$WORK"/train_*)
# shellcheck disable=SC2086
evaedge train $FT3_DIRS --preset small --steps "$FT3_STEPS" --batch 4 --crop 96x128 --lr 3e-4 \
  --time-limit "$FT3_TIME_LIMIT" --all-bins-loss --ckpt-every 250 --val "$WORK/val_mixed_900" \
  --val "$WORK/val_rand_950" --val "$WORK/val_slow_960" --threads 2 \
  --init "$WORK/evaflow-small-synth-ft.pt" --out "$WORK/evaflow-small-synth-ft3.pt" --resume
# stage 4 (issues 11 and 12): camera shake (motion that reverses inside a window) and real events.
# Supervised L1 on every bin of the synth windows plus the self-supervised contrast loss
# (docs/adapt.md) on the first 62 % of three real recordings (scripts/split_real.py; the rest and the
# two short samples stay held out). The shipped model was made in two legs: 4a without the slow
# recordings, stopped at step 800 (the 5,000 s schedule cut short: FT4A_STEPS), then 4b adds them
# (4a had begun to put flow on slow still-camera scenes).
python scripts/split_real.py --out "$WORK/real"
for s in 401 402 403 404 405 406 407 408; do echo "train_shake_$s $s"; done |
  xargs -P 2 -L 1 sh -c '[ -f "$0/$1/flow_gt.h5" ] || evaedge synth "$0/$1" --motion shake --seed "$2" \
    --seconds 2 --bins 11 --tau 5ms --height 240 --width 320 > /dev/null' "$WORK"
[ -f "$WORK/val_shake_970/flow_gt.h5" ] || evaedge synth "$WORK/val_shake_970" --motion shake --seed 970 \
  --seconds 1 --bins 11 --tau 5ms --height 240 --width 320 > /dev/null
REAL_SSL="--self-supervised $WORK/real/davis346_train.h5 --self-supervised $WORK/real/dvxplorer_train.h5
  --self-supervised $WORK/real/evt3db3_train.h5"
# The shipped run's data folder held a subset of the stage 1-3 recordings (no rotation_132, rand_205-220,
# slow_309-320); FT4_SUBSET=1 restricts stage 4 to that subset, to repeat it exactly.
SUBSET='train_rotation_132|train_rand_(20[5-9]|21[0-9]|220)|train_slow_(309|31[0-9]|320)'
stage4_dirs() { ls -d "$WORK"/train_* | { if [ "${FT4_SUBSET:-0}" = 1 ]; then grep -Ev "$SUBSET"; else cat; fi; }; }
# 4a: the stage 1-3 data without the slow recordings, the shake ones, real events
FT4A_DIRS=$(stage4_dirs | grep -v train_slow_)
# shellcheck disable=SC2086
evaedge train $FT4A_DIRS $REAL_SSL --preset small --steps "${FT4A_STEPS:-800}" --batch 4 --crop 96x128 \
  --lr 2e-4 --time-limit "${FT4A_TIME_LIMIT:-5000s}" --all-bins-loss --ckpt-every 100 \
  --val "$WORK/val_mixed_900" --val "$WORK/val_shake_970" --threads 1 \
  --init "$WORK/evaflow-small-synth-ft3.pt" --out "$WORK/evaflow-small-synth-ft4a.pt" --resume
# 4b: everything, slow recordings included
FT4B_DIRS=$(stage4_dirs)
# shellcheck disable=SC2086
evaedge train $FT4B_DIRS $REAL_SSL --preset small --steps "${FT4B_STEPS:-20000}" --batch 4 --crop 96x128 \
  --lr 1.5e-4 --time-limit "${FT4B_TIME_LIMIT:-1500s}" --all-bins-loss --ckpt-every 100 \
  --val "$WORK/val_mixed_900" --val "$WORK/val_shake_970" --threads 2 \
  --init "$WORK/evaflow-small-synth-ft4a.pt" --out "$WORK/evaflow-small-synth-ft4b.pt" --resume
# ship the weights without the optimizer state
python -c "from evaedge.models.checkpoint import strip_checkpoint as s; import sys; s(sys.argv[1], sys.argv[2])" \
  "$WORK/evaflow-small-synth-ft4b.pt" models/evaflow-small-synth.pt
ls -l models/evaflow-small-synth.pt
