#!/usr/bin/env bash
# Real events first: fine-tune the shipped default and edge models with the self-supervised,
# time-dense contrast loss on every real recording of ../shared/data/real/ that can be split (first
# 62 % of each trained on, the rest held out), windows drawn at any offset and augmented (time
# scaling 0.4-1.6, time reversal with polarity swap, turns, mirrors, dropout, noise, hot pixels),
# beside the supervised, time-dense L1 on synth recordings. Usage:
#   DATA=/path/to/synth scripts/train_real.sh [default|edge]   (DATA: made by the first block)
#   EXTRA=out/real-extra: also every recording of scripts/fetch_real_extra.py's folder
set -euo pipefail
cd "$(dirname "$0")/.."
WHICH=${1:-default}
DATA=${DATA:-out/real-train}
WORK=${WORK:-out/real-train}
REAL=${REAL:-../shared/data/real}
mkdir -p "$DATA" "$WORK"
gen() { d=$DATA/$1; shift; [ -f "$d/flow_gt.h5" ] || evaedge synth "$d" --bins 11 --tau 5ms --height 240 --width 320 "$@" > /dev/null; }
gen val_mixed_900 --seed 900 --seconds 1
gen val_shake_970 --motion shake --seed 970 --seconds 1
for s in 101 102 103 104; do gen train_mixed_$s --seed $s --seconds 2; done
for s in 401 402 403 404; do gen train_shake_$s --motion shake --seed $s --seconds 2; done
for s in 201 202 203 204 205 206; do gen train_rand_$s --randomize --seed $s --seconds 2; done
i=0; for s in 301 302 303 304; do
  gen train_slow_$s --randomize --seed $s --seconds 2 --motion objects --speed "$(echo 12 20 30 45 | cut -d' ' -f$((i + 1)))" --spin 0.25
  i=$((i + 1)); done
gen train_curved_111 --motion curved --seed 111 --seconds 2
gen train_linear_121 --motion linear --seed 121 --seconds 2
gen train_rotation_131 --motion rotation --seed 131 --seconds 2
SSL="--self-supervised $REAL/ros2-davis346-mcap --self-supervised $REAL/dvxplorer-aedat4-tonic/sample.aedat4
  --self-supervised $REAL/ros2-evt3-db3 --ssl-split 0.62 --ssl-weight 4 --ssl-batch 4 --ssl-time-scale 0.4:1.6"
for f in ${EXTRA:+"$EXTRA"/*}; do [ -f "$f" ] && SSL="$SSL --self-supervised $f"; done
VAL="--val $DATA/val_mixed_900 --val $DATA/val_shake_970"
# shellcheck disable=SC2086
case "$WHICH" in
  default) evaedge train "$DATA"/train_* $SSL $VAL --preset small --init models/evaflow-small-synth.pt \
             --steps 100000 --time-limit "${TIME_LIMIT:-5700s}" --batch 2 --crop 128x160 --lr 3e-4 \
             --all-bins-loss --ckpt-every 100 --threads "${THREADS:-1}" --out "$WORK/small-real.pt" --resume ;;
  edge) evaedge train "$DATA"/train_* $SSL $VAL --preset edge --init models/evaflow-edge-synth.pt \
             --steps 100000 --time-limit "${TIME_LIMIT:-5700s}" --batch 2 --crop 128x160 --lr 3e-4 \
             --all-bins-loss --ckpt-every 100 --threads "${THREADS:-1}" --out "$WORK/edge-real.pt" --resume ;;
  *) echo "usage: $0 [default|edge]" >&2; exit 2 ;;
esac
