"""Wall time per training step: supervised synth only, synth + self-supervised real, real only.

    python benchmarks/bench_selfsup.py --synth /work/data/synth/train_mixed_101 \
        --real /work/shared/data/real/dvxplorer-aedat4-tonic/sample.aedat4 --threads 1 2

Prints the median of --steps steps (after one warm-up step) per configuration and thread count,
with the CPU model and flags. The machine may be shared: quote the load beside the figures.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

import torch  # noqa: E402

from evaedge.models.config import get_preset  # noqa: E402
from evaedge.models.data import index_windows  # noqa: E402
from evaedge.models.realdata import load_real_windows  # noqa: E402
from evaedge.models.train import Trainer, TrainOptions  # noqa: E402


def cpu_line() -> str:
    model, flags = "?", set()
    with open("/proc/cpuinfo") as f:
        for line in f:
            if line.startswith("model name") and model == "?":
                model = line.split(":", 1)[1].strip()
            if line.startswith("flags"):
                flags = set(line.split(":", 1)[1].split())
    have = [f for f in ("avx2", "avx512f", "amx_tile") if f in flags]
    return f"{model}; {' '.join(have) or 'no avx2'}; load {os.getloadavg()[0]:.1f}; {os.cpu_count()} cpus"


def time_steps(trainer: Trainer, steps: int) -> float:
    trainer.train_step()  # warm-up
    times = []
    for _ in range(steps):
        t = time.perf_counter()
        trainer.train_step()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--synth", nargs="+", required=True)
    ap.add_argument("--real", nargs="+", required=True)
    ap.add_argument("--preset", default="small")
    ap.add_argument("--crop", default="96x128")
    ap.add_argument("--batch", type=int, default=4)
    ap.add_argument("--ssl-batch", type=int, default=2)
    ap.add_argument("--ssl-events", type=int, default=30000)
    ap.add_argument("--scored-bins", type=int, default=0)
    ap.add_argument("--steps", type=int, default=5)
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    args = ap.parse_args()
    crop = tuple(int(v) for v in args.crop.split("x"))
    cfg = get_preset(args.preset)
    synth = index_windows(args.synth, bins=cfg.bins, tau_us=cfg.tau_us, normalize=cfg.normalization, dense=True)
    real = load_real_windows(args.real, bins=cfg.bins, tau_us=cfg.tau_us, normalize=cfg.normalization)
    print(cpu_line())
    print(f"preset {args.preset}, crop {args.crop}, {len(synth)} synth and {len(real)} real windows, "
          f"ssl events/window {args.ssl_events}, scored bins {args.scored_bins or 'all'}")
    for threads in args.threads:
        torch.set_num_threads(threads)
        base = dict(steps=10**6, out=os.devnull, batch=args.batch, crop=crop, all_bins_loss=True, warmup=1)
        ssl = dict(ssl_data=tuple(args.real), ssl_batch=args.ssl_batch, ssl_events=args.ssl_events,
                   ssl_scored_bins=args.scored_bins)
        runs = [(f"synth L1 (batch {args.batch})", Trainer(cfg, synth, TrainOptions(**base), log=lambda *a: None)),
                (f"synth L1 + ssl (batch {args.batch} + {args.ssl_batch})",
                 Trainer(cfg, synth, TrainOptions(**base, **ssl), log=lambda *a: None, real=real)),
                (f"ssl only (batch {args.ssl_batch})",
                 Trainer(cfg, None, TrainOptions(**base, **ssl), log=lambda *a: None, real=real))]
        for name, trainer in runs:
            print(f"threads {threads}: {name}: median {time_steps(trainer, args.steps):.2f} s/step")


if __name__ == "__main__":
    main()
