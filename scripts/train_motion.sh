#!/usr/bin/env bash
# The motion stage of the shipped default and edge models: fine-tuning both on image speeds of
# handheld and vehicle cameras (5-20 px per 50 ms window; the earlier synth moved ~1-5 px) and on
# man-made structure (`synth --texture blocks`: long straight edges of two directions, the aperture
# problem of real scenes), beside the synth of the earlier stages.
#   1. data: 35 recordings like the earlier stages' (mixed, curved, linear, rotation, randomised,
#      slow, shake, photo-textured), 24 fast ones (speed 220-900 px/s, half photo-textured), 12
#      blocks ones (60-700 px/s) and one validation recording of each kind;
#   2. leg A on the first 59 (both presets from their shipped weights), leg B on all 71 from leg A's
#      --keep-best pick; leg B's pick ships. (The shipped leg A ran on a 5,700 s schedule, stopped
#      by hand after about 2,250 s to start leg B with the blocks data.)
# Usage: scripts/train_motion.sh [WORKDIR]   (default out/motion; LEGA_TIME_LIMIT, LEGB_TIME_LIMIT)
# Two CPU cores: about 20 min of data, then both presets side by side (one thread each),
# ~40 + 75 min.
set -euo pipefail
cd "$(dirname "$0")/.."
WORK=${1:-out/motion}
mkdir -p "$WORK"
[ -x .venv/bin/python ] && . .venv/bin/activate

gen() {  # gen NAME [synth options]: one 240x320, 11-bin, 5 ms recording, unless it exists
  local d="$WORK/$1"; shift
  [ -f "$d/flow_gt.h5" ] || evaedge synth "$d" --bins 11 --tau 5ms --height 240 --width 320 "$@" > /dev/null
}
speed() { python -c "import math,random; r=random.Random($1); print(round(math.exp(r.uniform(math.log($2), math.log($3)))))"; }

# the earlier stages' kinds of data
gen val_mixed_900 --seed 900 --seconds 1
for s in 101 102 103 104; do gen train_mixed_$s --seed $s --seconds 2; done
for s in 401 402 403 404; do gen train_shake_$s --motion shake --seed $s --seconds 2; done
for s in 201 202 203 204 205 206; do gen train_rand_$s --randomize --seed $s --seconds 2; done
set -- 12 20 30 45
for s in 301 302 303 304; do gen train_slow_$s --randomize --seed $s --seconds 2 --motion objects --speed $1 --spin 0.25; shift; done
gen train_curved_111 --motion curved --seed 111 --seconds 2
gen train_linear_121 --motion linear --seed 121 --seconds 2
gen train_rotation_131 --motion rotation --seed 131 --seconds 2
for s in 501 502 503 504; do gen train_photo_mixed_$s --seed $s --seconds 2 --texture photo; done
for s in 511 512 513 514 515 516; do gen train_photo_rand_$s --randomize --photo-share 1.0 --seed $s --seconds 2; done
for s in 521 522; do gen train_photo_shake_$s --motion shake --seed $s --seconds 2 --texture photo; done
# fast: every motion at handheld speeds
motions=(mixed linear curved rotation shake mixed curved objects)
for i in $(seq 0 23); do
  s=$((601 + i)); m=${motions[$((i % 8))]}; sp=$(speed $s 220 900)
  [ "$m" = shake ] && sp=$((sp / 2))  # shake peaks at 1.5-3x its speed
  gen train_fast_${m}_$s --randomize --seed $s --motion "$m" --speed "$sp" --seconds 2 --photo-share 0.5
done
gen val_fast_980 --seed 980 --speed 500 --seconds 1 --texture photo-val
# blocks: man-made structure, slow to fast
motions=(linear mixed curved rotation shake mixed curved linear rotation mixed shake curved)
for i in $(seq 0 11); do
  s=$((701 + i)); m=${motions[$i]}; sp=$(speed $s 60 700)
  [ "$m" = shake ] && sp=$((sp / 2))
  gen train_blocks_${m}_$s --randomize --seed $s --motion "$m" --speed "$sp" --seconds 2 --texture blocks
done
gen val_blocks_985 --seed 985 --speed 250 --seconds 1 --texture blocks

COMMON="--steps 100000 --batch 4 --crop 128x160 --all-bins-loss --threads 1 --ckpt-every 250 --keep-best
  --ema 0.998 --val $WORK/val_mixed_900 --val $WORK/val_fast_980"
LEG_A=$(ls -d "$WORK"/train_* | grep -v train_blocks_)
LEG_B=$(ls -d "$WORK"/train_*)
leg() {  # leg PRESET NAME INIT SEED LR TIME DIRS... [--val ...]
  local preset=$1 name=$2 init=$3 seed=$4 lr=$5 limit=$6; shift 6
  # shellcheck disable=SC2086
  evaedge train "$@" $COMMON --preset "$preset" --init "$init" --seed "$seed" --lr "$lr" \
    --time-limit "$limit" --out "$WORK/$name.pt" --resume > "$WORK/$name.log" 2>&1
}
# shellcheck disable=SC2086
{ leg small small-a models/evaflow-small-synth.pt 41 1e-4 "${LEGA_TIME_LIMIT:-2250s}" $LEG_A &
  leg edge edge-a models/evaflow-edge-synth.pt 42 1e-4 "${LEGA_TIME_LIMIT:-2250s}" $LEG_A; wait; }
# shellcheck disable=SC2086
{ leg small small-b "$WORK/small-a.best.pt" 43 8e-5 "${LEGB_TIME_LIMIT:-4400s}" $LEG_B --val "$WORK/val_blocks_985" &
  leg edge edge-b "$WORK/edge-a.best.pt" 44 8e-5 "${LEGB_TIME_LIMIT:-4400s}" $LEG_B --val "$WORK/val_blocks_985"; wait; }
strip() { python -c "import sys; from evaedge.models.checkpoint import strip_checkpoint; strip_checkpoint(*sys.argv[1:])" "$@"; }
strip "$WORK/small-b.best.pt" models/evaflow-small-synth.pt
strip "$WORK/edge-b.best.pt" models/evaflow-edge-synth.pt
evaedge export models/evaflow-small-synth.pt --dynamic -o evaedge/assets/default.onnx
evaedge export models/evaflow-edge-synth.pt --dynamic -o evaedge/assets/edge.onnx
