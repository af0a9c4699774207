"""The `evaedge train` command body (torch): index the data, build the Trainer, show progress.

Imported by commands/train.py only after its torch check, so the CLI starts without torch."""

from __future__ import annotations

import torch
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

from evaedge.models.config import get_preset
from evaedge.models.data import index_windows
from evaedge.models.device import init_distributed, resolve_device
from evaedge.models.distill import load_teacher
from evaedge.models.selfsup_train import HeldoutVerdict, heldout_rfwl, heldout_shift_rfwl
from evaedge.models.stream import default_workers
from evaedge.models.train import Trainer, TrainOptions


def run_training(*, data, preset, steps, out, batch, lr, crop, bins, tau_us, val, ckpt_every,
                 resume, all_bins_loss, seed, threads, time_limit_s=0.0,
                 init=None, ssl=None, config=None, init_encoder=None, freeze_encoder=False,
                 keep_best=False, ema=0.0, loss="l1", distill=None, distill_weight=0.5,
                 device="cpu", precision="fp32", workers=None, dsec_split=None, lr_drop_at=0) -> None:
    """ssl: a selfsup_train.SelfSupData (self-supervised recordings and their options) or None;
    config: the model config to train (adapt: the --init checkpoint's), else the preset's;
    distill: a teacher checkpoint whose flows are blended into the targets (models/distill.py);
    dsec_split: train on this random share of the windows, validate on the rest (fixed seed);
    workers: DataLoader worker processes (None: stream.default_workers())."""
    if threads:
        torch.set_num_threads(threads)
    where = resolve_device(device)
    rank, world = init_distributed(where)
    console = Console(stderr=True, quiet=rank != 0)
    if config is None:
        config = get_preset(preset)
        config = config.replace(bins=bins or config.bins, tau_us=tau_us or config.tau_us)
    train_set = _index(data, config, all_bins_loss) if data else None
    val_set = _index(val, config, False) if val else None
    if dsec_split is not None and train_set is not None:
        train_set, held = train_set.split(dsec_split)
        val_set = held if val_set is None else val_set
    workers = default_workers() if workers is None else workers
    if train_set is not None:
        console.print(f"{len(train_set)} training windows {train_set.size[0]}x{train_set.size[1]}, "
                      f"{config.bins} bins, τ = {config.tau_us} µs"
                      + (f"; {len(val_set)} validation windows" if val_set else "")
                      + f"; streamed by {workers} worker(s); {world} process(es) on {where}, {precision}")
    teacher = _teacher(console, distill, distill_weight, config) if distill and train_set else None
    real_set, real_val = ssl.load(console, config, crop) if ssl is not None else (None, None)
    opts = TrainOptions(steps=steps, out=out, batch=batch, lr=lr, crop=crop,
                        all_bins_loss=all_bins_loss, ckpt_every=ckpt_every, resume=resume,
                        seed=seed, data=tuple(data), warmup=min(100, max(steps // 10, 1)),
                        time_limit_s=time_limit_s, init=init, init_encoder=init_encoder,
                        freeze_encoder=freeze_encoder, keep_best=keep_best, ema=ema, loss=loss,
                        distill=distill, distill_weight=distill_weight, precision=precision,
                        workers=workers, lr_drop_at=lr_drop_at,
                        **(ssl.options() if ssl else {}))
    trainer = Trainer(config, train_set, opts, val_set, log=console.print, real=real_set,
                      real_val=real_val, device=where, teacher=teacher)
    if trainer.step:
        console.print(f"resumed {out} at step {trainer.step}")
    elif init:
        console.print(f"fine-tuning from the weights of {init}")
    if not trainer.step and init_encoder:
        console.print(f"encoder from {init_encoder}" + (" (frozen)" if freeze_encoder else ""))
    verdict = _heldout_start(console, trainer, real_val) if real_val is not None and rank == 0 else None
    columns = (TextColumn("[bold]train"), BarColumn(), MofNCompleteColumn(),
               TextColumn("loss {task.fields[loss]:.4f}  {task.fields[rate]:.1f} samples/s"),
               TimeRemainingColumn())
    plain = not console.is_terminal  # a log file: a line every 50 steps instead of a live bar
    with Progress(*columns, console=console, disable=rank != 0 or plain) as bar:
        task = bar.add_task("train", total=steps, completed=trainer.step, loss=float("nan"), rate=0.0)

        def on_step(step, loss, rate):
            bar.update(task, completed=step, loss=loss, rate=rate)
            if plain and step % 50 == 0:
                console.print(f"step {step}/{steps}  loss {loss:.4f}  {rate:.1f} samples/s")

        trainer.run(on_step)
    console.print(f"wrote {out} (step {trainer.step}, {trainer.elapsed_s:.0f} s of training)")
    if verdict is not None:
        console.print(_heldout_end(trainer, real_val, verdict).line(), highlight=False, soft_wrap=True)
    if world > 1:
        torch.distributed.destroy_process_group()


def _heldout_start(console, trainer, real_val) -> HeldoutVerdict:
    """The held-out RFWL before this run's first step, beside the global shift's (computed once:
    it does not change with the model), printed as one line."""
    with console.status("scoring the held-out windows before training"):
        verdict = HeldoutVerdict(start=heldout_rfwl(trainer.scored, real_val),
                                 shift=heldout_shift_rfwl(real_val), start_step=trainer.step)
    console.print(verdict.line(), highlight=False, soft_wrap=True)
    return verdict


def _heldout_end(trainer, real_val, verdict: HeldoutVerdict) -> HeldoutVerdict:
    """The verdict with the run's last held-out RFWL (its last checkpoint's, else scored now)."""
    last = trainer.history[-1] if trainer.history else {}
    if last.get("step") == trainer.step and "val_rfwl" in last:
        return verdict.finished(last["val_rfwl"], trainer.step)
    return verdict.finished(heldout_rfwl(trainer.scored, real_val), trainer.step)


def _teacher(console, path, weight, config):
    console.print(f"targets: {1 - weight:g} × ground truth + {weight:g} × {path}'s flows "
                  "(on each step's crops)")
    return load_teacher(path, config)


def _index(paths, config, dense):
    return index_windows(paths, bins=config.bins, tau_us=config.tau_us,
                         normalize=config.normalization, dense=dense)
