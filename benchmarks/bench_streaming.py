"""Training data streamed from disk against the in-memory path it replaced (docs/benchmarks.md).

throughput: training windows/s of the same Trainer (same model, crop, batch), interleaved rounds:
  - in-memory: every window precomputed into float16 arrays first (the removed models/data.py
    path: its precompute time is reported apart), each step's crops cut in the training process;
  - streaming with W workers: a fresh DataLoader per round (worker start-up counted), samples
    built in W worker processes (0: in the training process).
compile: a training step of the model eager and under torch.compile, interleaved.
rss: the peak memory of `evaedge train` for each data list given: the training process and its
workers summed (PSS, and RSS, which counts pages the forked workers share with it once in each),
sampled from /proc every 0.2 s, and the training process's own peak RSS (VmHWM).

    python benchmarks/bench_streaming.py throughput DIR... [--rounds 5 --steps 10 --workers 0 1 2]
    python benchmarks/bench_streaming.py compile [--preset small --crop 96x128 --batch 4]
    python benchmarks/bench_streaming.py rss --runs "A B" "A B C D ..." -- TRAIN_OPTIONS...
"""

from __future__ import annotations

import argparse
import os
import shlex
import subprocess
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from machine import cpu_line  # noqa: E402


# --- throughput ----------------------------------------------------------------------------------

def _in_memory(index):
    """All windows' bins / flows / valid as float16 / bool arrays (what the old loader kept)."""
    parts = [index.read(i) for i in range(len(index))]
    bins = np.stack([p[0] for p in parts]).astype(np.float16)
    flows = np.stack([p[1] for p in parts]).astype(np.float16)
    return bins, flows, np.stack([p[2] for p in parts])


def _memory_batch(arrays, batch, crop, rng):
    """The old sample_batch: random windows, random crop, flip with u negated, to float32."""
    import torch

    from evaedge.models.stream import Batch

    bins_all, flows_all, valid_all = arrays
    h, w = bins_all.shape[-2:]
    out = []
    for k in rng.integers(0, len(bins_all), batch):
        y0, x0 = rng.integers(0, h - crop[0] + 1), rng.integers(0, w - crop[1] + 1)
        box = (slice(y0, y0 + crop[0]), slice(x0, x0 + crop[1]))
        b = bins_all[k][(...,) + box].astype(np.float32)
        f = flows_all[k][(...,) + box].astype(np.float32)
        v = valid_all[k][(...,) + box]
        if rng.random() < 0.5:
            b, f, v = b[..., ::-1], f[..., ::-1] * np.array([-1, 1], np.float32)[:, None, None], v[..., ::-1]
        out.append((b, f, v))
    return Batch(tuple(torch.from_numpy(np.ascontiguousarray(np.stack(a))) for a in zip(*out)))


def throughput(args) -> None:
    import torch

    from evaedge.models.config import get_preset
    from evaedge.models.data import index_windows
    from evaedge.models.stream import step_loader
    from evaedge.models.train import Trainer, TrainOptions

    torch.set_num_threads(args.threads)
    config = get_preset(args.preset)
    crop = tuple(int(v) for v in args.crop.split("x"))
    index = index_windows(args.data, bins=config.bins, tau_us=config.tau_us,
                          normalize=config.normalization, dense=True)
    t0 = time.perf_counter()
    arrays = _in_memory(index)
    precompute_s = time.perf_counter() - t0
    opts = TrainOptions(steps=10 ** 9, out=os.devnull, batch=args.batch, crop=crop, all_bins_loss=True, warmup=5)
    trainer = Trainer(config, index, opts, log=lambda *a: None)
    rng = np.random.default_rng(0)
    for _ in range(2):  # warm-up: first steps allocate
        trainer.train_step(_memory_batch(arrays, args.batch, crop, rng))
    modes = ["in-memory"] + [f"workers {w}" for w in args.workers]
    rates = {m: [] for m in modes}
    for r in range(args.rounds):
        for mode in modes:
            t = time.perf_counter()
            if mode == "in-memory":
                for _ in range(args.steps):
                    trainer.train_step(_memory_batch(arrays, args.batch, crop, rng))
            else:
                start = trainer.step
                loader = step_loader(trainer.samples, trainer.shard, start, start + args.steps,
                                     int(mode.split()[1]))
                for batch in loader:
                    trainer.train_step(batch)
                del loader
            rates[mode].append(args.steps * args.batch / (time.perf_counter() - t))
        print(f"round {r + 1}: " + ", ".join(f"{m} {rates[m][-1]:.2f}" for m in modes), flush=True)
    print(cpu_line())
    print(f"{len(index)} windows {index.size[0]}x{index.size[1]}, preset {args.preset}, crop {args.crop}, "
          f"batch {args.batch}, {args.threads} torch threads; in-memory precompute {precompute_s:.1f} s, "
          f"{sum(a.nbytes for a in arrays) / 2 ** 20:.0f} MiB")
    base = np.median(rates["in-memory"])
    print("| loader | windows/s (median of %d rounds of %d steps) | vs in-memory |" % (args.rounds, args.steps))
    print("|---|---|---|")
    for mode in modes:
        med = np.median(rates[mode])
        ratios = np.array(rates[mode]) / np.array(rates["in-memory"])
        print(f"| {mode} | {med:.2f} | {np.median(ratios):.2f}× (rounds {ratios.min():.2f}-{ratios.max():.2f}) |")
    print(f"(in-memory median {base:.2f} windows/s)")


# --- torch.compile ------------------------------------------------------------------------------

def compile_speed(args) -> None:
    """Forward + backward + Adam step of the same model eager and torch.compile'd, interleaved."""
    import torch

    from evaedge.models.config import get_preset
    from evaedge.models.evaflow import EvaFlow

    torch.set_num_threads(args.threads)
    config = get_preset(args.preset)
    h, w = (int(v) for v in args.crop.split("x"))
    torch.manual_seed(0)
    bins = torch.randn(args.batch, config.bins, h, w)
    eager = EvaFlow(config)
    compiled_model = EvaFlow(config)
    compiled_model.load_state_dict(eager.state_dict())
    nets = {"eager": eager, "torch.compile": torch.compile(compiled_model)}
    opts = {k: torch.optim.Adam(m.parameters(), 1e-4) for k, m in nets.items()}

    def step(name):
        loss = nets[name](bins).abs().mean()
        opts[name].zero_grad()
        loss.backward()
        opts[name].step()

    t = time.perf_counter()
    for name in nets:
        for _ in range(2):
            step(name)
        print(f"{name}: first steps {time.perf_counter() - t:.1f} s (compilation)", flush=True)
        t = time.perf_counter()
    rates = {k: [] for k in nets}
    for r in range(args.rounds):
        for name in nets:
            t = time.perf_counter()
            for _ in range(args.steps):
                step(name)
            rates[name].append(args.steps * args.batch / (time.perf_counter() - t))
        print(f"round {r + 1}: " + ", ".join(f"{k} {v[-1]:.2f}" for k, v in rates.items()), flush=True)
    print(cpu_line())
    ratio = np.median(np.array(rates["torch.compile"]) / np.array(rates["eager"]))
    print(f"preset {args.preset}, {args.batch}x{config.bins}x{h}x{w}: eager {np.median(rates['eager']):.2f}, "
          f"compiled {np.median(rates['torch.compile']):.2f} windows/s (median ratio {ratio:.2f}x)")


# --- peak RSS ------------------------------------------------------------------------------------

def _tree(pid: int) -> list[int]:
    """pid and every descendant (from /proc)."""
    children = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as f:
                    ppid = int(f.read().rsplit(")", 1)[1].split()[1])
                children.setdefault(ppid, []).append(int(entry))
            except (OSError, IndexError, ValueError):
                pass
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        out.append(p)
        todo += children.get(p, [])
    return out


def _kib(path: str, key: str) -> int:
    try:
        with open(path) as f:
            return next(int(line.split()[1]) for line in f if line.startswith(key))
    except (OSError, StopIteration):
        return 0


def peak_memory(cmd: list[str]) -> tuple[float, float, float, int]:
    """(peak MiB summed over the process tree as PSS (shared pages split between the processes
    that share them) and as RSS (counted in each), the training process's own peak RSS, exit code)."""
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    pss = rss_sum = main = 0
    while proc.poll() is None:
        tree = _tree(proc.pid)
        pss = max(pss, sum(_kib(f"/proc/{p}/smaps_rollup", "Pss:") for p in tree))
        rss_sum = max(rss_sum, sum(_kib(f"/proc/{p}/status", "VmRSS:") for p in tree))
        main = max(main, _kib(f"/proc/{proc.pid}/status", "VmHWM:"))
        time.sleep(0.2)
    err = proc.stderr.read()
    if proc.returncode:
        print(err[-2000:], file=sys.stderr)
    return pss / 1024, rss_sum / 1024, main / 1024, proc.returncode


def rss(args) -> None:
    print(cpu_line())
    print("| data | peak PSS, all processes | peak RSS summed | training process peak RSS | |")
    for run in args.runs:
        data = shlex.split(run)
        cmd = [sys.executable, "-m", "evaedge.cli", "train", *data, *args.train_options]
        pss, rss_sum, main, code = peak_memory(cmd)
        print(f"| {len(data)} data paths | {pss:.0f} MiB | {rss_sum:.0f} MiB | {main:.0f} MiB | exit {code} |",
              flush=True)
    print("command: evaedge train DATA... " + " ".join(args.train_options))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="what", required=True)
    t = sub.add_parser("throughput")
    t.add_argument("data", nargs="+")
    t.add_argument("--preset", default="small")
    t.add_argument("--crop", default="96x128")
    t.add_argument("--batch", type=int, default=4)
    t.add_argument("--threads", type=int, default=2)
    t.add_argument("--rounds", type=int, default=5)
    t.add_argument("--steps", type=int, default=10)
    t.add_argument("--workers", type=int, nargs="+", default=[0, 1, 2])
    c = sub.add_parser("compile")
    c.add_argument("--preset", default="small")
    c.add_argument("--crop", default="96x128")
    c.add_argument("--batch", type=int, default=4)
    c.add_argument("--threads", type=int, default=2)
    c.add_argument("--rounds", type=int, default=5)
    c.add_argument("--steps", type=int, default=5)
    r = sub.add_parser("rss")
    r.add_argument("--runs", nargs="+", required=True, help="one quoted list of data paths per run")
    r.add_argument("train_options", nargs=argparse.REMAINDER, help="after --: evaedge train's options")
    args = ap.parse_args()
    if args.what == "rss":
        args.train_options = [a for a in args.train_options if a != "--"]
        rss(args)
    elif args.what == "compile":
        compile_speed(args)
    else:
        throughput(args)


if __name__ == "__main__":
    main()
