#!/usr/bin/env bash
# The paper's DSEC recipe (EVA-Flow, Sec. 4): the `dsec` preset (21 bins of 5 ms: DSEC's 100 ms
# flow intervals), Adam, batch 6, lr 5e-4 for 100 k iterations, then 10 k more at lr/10, random
# 288×384 crops and horizontal flips (p = 0.5), on 80 % of DSEC's training windows (a random split
# with a fixed seed; the other 20 % validate). Then the ONNX export and, if the tree has the test
# side, the DSEC-Flow benchmark submission.
# Usage: scripts/train_dsec.sh DSEC_ROOT [OUT_DIR]      (default OUT_DIR: out/dsec)
# Environment: NPROC (processes = GPUs, via torchrun; the batch of 6 is split between them),
# DEVICE (auto), PRECISION (fp32; bf16 on a recent GPU), WORKERS (8 per process),
# STEPS (110000) and DROP_AT (100000). Resumable: run it again after a stop.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=${1:?usage: scripts/train_dsec.sh DSEC_ROOT [OUT_DIR]}
OUT=${2:-out/dsec}
NPROC=${NPROC:-1}
STEPS=${STEPS:-110000}
DROP_AT=${DROP_AT:-100000}
if [ $((6 % NPROC)) -ne 0 ]; then echo "train_dsec.sh: NPROC must divide the batch of 6" >&2; exit 1; fi
mkdir -p "$OUT"
if [ "$NPROC" -gt 1 ]; then
  LAUNCH=(python -m torch.distributed.run --standalone --nproc_per_node "$NPROC" -m evaedge.cli)
else
  LAUNCH=(evaedge)
fi
"${LAUNCH[@]}" train "$ROOT" --preset dsec --dsec-split 0.8 \
  --batch $((6 / NPROC)) --lr 5e-4 --steps "$STEPS" --lr-drop-at "$DROP_AT" --crop 288x384 \
  --device "${DEVICE:-auto}" --precision "${PRECISION:-fp32}" --workers "${WORKERS:-8}" \
  --ckpt-every 1000 --keep-best --out "$OUT/evaflow-dsec.pt" --resume
evaedge export "$OUT/evaflow-dsec.best.pt" --dynamic -o "$OUT/evaflow-dsec.onnx"
if [ -d "$ROOT/test_events" ]; then
  evaedge dsec-submit "$ROOT" --model "$OUT/evaflow-dsec.onnx" -o "$OUT/submission"
fi
