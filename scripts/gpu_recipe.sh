#!/usr/bin/env bash
# Train on a lent accelerator in about ten minutes, start to finish, leaving everything in one folder:
# 1. synth training data on every core at once (`evaedge synth`, one process per recording), and
#    validation recordings of seeds the training never sees;
# 2. `evaedge train` with the streaming loader (WORKERS processes build the samples beside the
#    GPU), bf16 autocast on a GPU, a fixed time budget (the learning rate follows the clock);
#    GPU utilisation sampled every second by nvidia-smi where there is one;
# 3. `evaedge export --dynamic`, then `evaedge run` + `evaedge eval` on each unseen seed
#    (EPE per recording as JSON, a flow-colour PNG of every window);
# 4. WORK/summary.md: the commands' figures in one table.
# It runs (slowly) on a CPU too: CI calls it with a tiny budget (tests/test_gpu_recipe.py).
# Usage: scripts/gpu_recipe.sh [WORK]     (default out/gpu_recipe)
# Environment (defaults for one GPU + 16 cores): RECORDINGS 32, SYNTH_SECONDS 2 (each), HEIGHT 240, WIDTH 320,
# PRESET small, BATCH 16, CROP 192x256, TIME_LIMIT 420s, STEPS 100000, DEVICE auto,
# PRECISION (bf16 on a GPU, else fp32), WORKERS (cores − 2), VAL_SEEDS "9001 9002", JOBS (cores).
set -euo pipefail
cd "$(dirname "$0")/.."
WORK=${1:-out/gpu_recipe}
CORES=$(nproc)
RECORDINGS=${RECORDINGS:-32}
SECONDS_EACH=${SYNTH_SECONDS:-2}
HEIGHT=${HEIGHT:-240}
WIDTH=${WIDTH:-320}
PRESET=${PRESET:-small}
BINS=${BINS:-11}
BATCH=${BATCH:-16}
CROP=${CROP:-192x256}
TIME_LIMIT=${TIME_LIMIT:-420s}
STEPS=${STEPS:-100000}
DEVICE=${DEVICE:-auto}
JOBS=${JOBS:-$CORES}
WORKERS=${WORKERS:-$((CORES > 3 ? CORES - 2 : 1))}
VAL_SEEDS=${VAL_SEEDS:-"9001 9002"}
GPU=$(python -c "import torch; print(int(torch.cuda.is_available()))")
PRECISION=${PRECISION:-$([ "$GPU" = 1 ] && echo bf16 || echo fp32)}
mkdir -p "$WORK/data" "$WORK/eval" "$WORK/figures"
exec > >(tee -a "$WORK/recipe.log") 2>&1
echo "gpu_recipe: $CORES cores, GPU $GPU, device $DEVICE, precision $PRECISION, $WORKERS workers"

# 1. data: "name seed motion" lines, one synth process each, JOBS at a time
MOTIONS=(mixed curved linear rotation shake objects)
{
  for k in $(seq 1 "$RECORDINGS"); do echo "train_$k $((100 + k)) ${MOTIONS[$((k % 6))]}"; done
  for s in $VAL_SEEDS; do echo "val_$s $s mixed"; done
} | xargs -P "$JOBS" -L 1 sh -c '[ -f "$0/data/$5/flow_gt.h5" ] || evaedge synth "$0/data/$5" \
  --seed "$6" --motion "$7" --seconds "$1" --height "$2" --width "$3" --tau 5ms --bins "$4" \
  > /dev/null' "$WORK" "$SECONDS_EACH" "$HEIGHT" "$WIDTH" "$BINS"
t_data=$SECONDS
echo "synth data: $RECORDINGS + $(echo "$VAL_SEEDS" | wc -w) recordings in ${t_data} s"

# 2. training, with the GPU's utilisation beside it
if command -v nvidia-smi > /dev/null && [ "$GPU" = 1 ]; then
  nvidia-smi --query-gpu=timestamp,utilization.gpu,memory.used --format=csv,noheader -l 1 \
    > "$WORK/gpu_utilisation.csv" &
  SMI=$!
  trap 'kill "$SMI" 2> /dev/null || true' EXIT
fi
VAL_ARGS=()
for s in $VAL_SEEDS; do VAL_ARGS+=(--val "$WORK/data/val_$s"); done
# shellcheck disable=SC2046
evaedge train $(ls -d "$WORK"/data/train_*) --preset "$PRESET" --bins "$BINS" --steps "$STEPS" \
  --time-limit "$TIME_LIMIT" --batch "$BATCH" --crop "$CROP" --all-bins-loss --device "$DEVICE" \
  --precision "$PRECISION" --workers "$WORKERS" --ckpt-every 200 "${VAL_ARGS[@]}" --keep-best \
  --out "$WORK/model.pt" --resume 2>&1 | tee "$WORK/train.log"
t_train=$((SECONDS - t_data))
[ -n "${SMI:-}" ] && kill "$SMI" 2> /dev/null || true

# 3. export and evaluation on the unseen seeds
evaedge export "$WORK/model.best.pt" --dynamic -o "$WORK/model.onnx" > /dev/null
for s in $VAL_SEEDS; do
  evaedge run "$WORK/data/val_$s/events.h5" --model "$WORK/model.onnx" -o "$WORK/eval/val_$s.flows.h5" \
    --viz "$WORK/figures/val_$s" --force > /dev/null
  evaedge eval "$WORK/eval/val_$s.flows.h5" "$WORK/data/val_$s/flow_gt.h5" --json "$WORK/eval/val_$s.json" \
    > "$WORK/eval/val_$s.txt"
done

# 4. the summary
python - "$WORK" "$t_data" "$t_train" "$PRESET" "$DEVICE" "$PRECISION" "$WORKERS" "$BATCH" "$CROP" <<'PY'
import glob, json, os, sys
import torch
work, t_data, t_train, preset, device, precision, workers, batch, crop = sys.argv[1:]
meta = torch.load(os.path.join(work, "model.best.pt"), map_location="cpu", weights_only=True)["meta"]
last = torch.load(os.path.join(work, "model.pt"), map_location="cpu", weights_only=True)["meta"]
rows = []
for path in sorted(glob.glob(os.path.join(work, "eval", "*.json"))):
    report = json.load(open(path))
    rows.append(f"| {os.path.basename(path)[:-5]} | {report['frames']} | {report['overall']['EPE']:.3f} |")
util = os.path.join(work, "gpu_utilisation.csv")
gpu = ""
if os.path.exists(util):
    values = [float(line.split(",")[1].split()[0]) for line in open(util) if line.count(",") >= 2]
    if values:
        values.sort()
        gpu = f"GPU utilisation while training: median {values[len(values) // 2]:.0f} % over {len(values)} s\n"
text = (f"# GPU recipe\n\npreset {preset}, batch {batch}, crop {crop}, device {device}, {precision}, "
        f"{workers} workers; synth {t_data} s, training {t_train} s; {last['step']} steps, "
        f"best checkpoint at step {meta['step']} ({meta['history'][-1].get('val_epe', float('nan')):.3f} "
        f"validation EPE at its last record)\n\n" + gpu +
        "\n| unseen recording | frames | EPE (px) |\n|---|---|---|\n" + "\n".join(rows) + "\n\n"
        "Files: model.pt (last), model.best.pt, model.onnx, eval/*.json, figures/, train.log, recipe.log\n")
open(os.path.join(work, "summary.md"), "w").write(text)
print(text)
PY
