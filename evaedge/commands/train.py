"""`evaedge train DATA... --preset P --steps N --out CKPT` (torch; extra `train`)."""

from __future__ import annotations

from enum import Enum
from pathlib import Path
from typing import Annotated, Optional

import typer

from evaedge.contract import DEFAULT_SIZE_MULTIPLE
from evaedge.fileio import check_output
from evaedge.commands._common import duration_us, parse_crop, require_extra, self_supervised_data


class Precision(str, Enum):  # models.device.PRECISIONS
    fp32 = "fp32"
    bf16 = "bf16"
    fp16 = "fp16"


class FlowLoss(str, Enum):  # models.supervised.FLOW_LOSSES (not imported: the CLI starts without torch)
    l1 = "l1"
    epe = "epe"


def train(
    data: Annotated[list[Path], typer.Argument(help="synth recording dirs (events.h5 + flow_gt.h5), "
                                               "DSEC-layout sequence dirs (events.h5 + flow PNGs) "
                                               "or a DSEC root (train_events/ + train_optical_flow/)")],
    preset: Annotated[str, typer.Option(help="model preset: dsec, small, edge or tiny (see `evaedge models`)")],
    steps: Annotated[int, typer.Option(min=1, help="optimizer steps to train to (total, also on --resume)")],
    out: Annotated[Path, typer.Option(help="checkpoint path (written atomically every --ckpt-every steps)")],
    batch: Annotated[int, typer.Option(min=1, help="windows per step (per process under torchrun)")] = 4,
    lr: Annotated[float, typer.Option(help="Adam learning rate (warm-up, then cosine to 5 %)")] = 5e-4,
    crop: Annotated[str, typer.Option(help=f"random crop HxW (multiples of {DEFAULT_SIZE_MULTIPLE})")] = "128x160",
    bins: Annotated[Optional[int], typer.Option(min=2, help="bins per window [preset's]")] = None,
    tau: Annotated[Optional[str], typer.Option(help="bin spacing τ, e.g. 5ms [preset's]")] = None,
    val: Annotated[Optional[list[Path]], typer.Option(help="held-out data for validation EPE "
                                                      "(repeat the option for several)")] = None,
    ckpt_every: Annotated[int, typer.Option(min=1, help="checkpoint (and validate) every K steps")] = 500,
    keep_best: Annotated[bool, typer.Option(help="also keep the checkpoint of the lowest validation "
                                            "EPE so far as OUT.best.pt (needs --val)")] = False,
    resume: Annotated[bool, typer.Option(help="continue from --out if it exists")] = False,
    init: Annotated[Optional[Path], typer.Option(help="fine-tune: start from this checkpoint's "
                                                 "weights (same preset, or one with narrower SMR "
                                                 "levels: widened, the same flows to start; fresh "
                                                 "optimizer and schedule; --resume takes precedence)")] = None,
    init_encoder: Annotated[Optional[Path], typer.Option(
        help="transfer: the encoder's weights from this checkpoint (any preset whose encoder has "
        "the same widths, e.g. the default model for --preset edge); with --init, over its encoder")] = None,
    freeze_encoder: Annotated[bool, typer.Option(help="train everything but the encoder (with "
                                                 "--init-encoder: faster steps on features that "
                                                 "already carry motion)")] = False,
    all_bins_loss: Annotated[bool, typer.Option(help="L1 on every bin's flow, not only the last "
                                                "(needs time-dense GT: synth)")] = False,
    loss: Annotated[FlowLoss, typer.Option(help="the supervised flow loss: l1 (|du| + |dv|) or epe "
                                           "(the end-point error, what `eval` reports)")] = FlowLoss.l1,
    ema: Annotated[float, typer.Option(min=0.0, max=0.99999, help="keep an exponential moving average "
                                       "of the weights with this decay (e.g. 0.999; 0: off): "
                                       "checkpoints, --val and --keep-best hold the average, "
                                       "--resume continues the raw weights")] = 0.0,
    distill: Annotated[Optional[Path], typer.Option(
        help="a teacher checkpoint (e.g. the default model for --preset edge): its full-frame "
        "flows are blended into the training targets, computed once before training")] = None,
    distill_weight: Annotated[float, typer.Option(min=0.0, max=1.0, help="the teacher's share of "
                                                  "the targets with --distill")] = 0.5,
    seed: Annotated[int, typer.Option(help="random seed (weights, batches)")] = 0,
    threads: Annotated[Optional[int], typer.Option(min=1, help="torch intra-op threads")] = None,
    time_limit: Annotated[Optional[str], typer.Option(help="stop after this much training time "
                                                      "(e.g. 2700s); the learning-rate "
                                                      "schedule then follows the clock")] = None,
    self_supervised: Annotated[Optional[list[Path]], typer.Option(
        "--self-supervised", help="unlabelled recordings (any format `evaedge run` reads; repeat the "
        "option) trained with the self-supervised contrast loss beside the synth L1 (docs/adapt.md)")] = None,
    ssl_weight: Annotated[float, typer.Option(help="weight of the self-supervised loss")] = 1.0,
    ssl_start: Annotated[Optional[str], typer.Option(help="use the --self-supervised recordings from this "
                                                     "time on (duration from the first event, e.g. 0.2s)")] = None,
    ssl_end: Annotated[Optional[str], typer.Option(help="... up to this time; the rest is held out and "
                                                   "scored by RFWL at each checkpoint")] = None,
    ssl_split: Annotated[Optional[float], typer.Option(min=0.05, max=0.95, help="train on the first "
                                                       "share of each --self-supervised recording, hold "
                                                       "out the rest (e.g. 0.62; instead of --ssl-end)")] = None,
    ssl_augment: Annotated[bool, typer.Option(help="augment the real windows (time scaling and "
                                              "reversal, turns, mirrors, dropout, noise: docs/adapt.md)")] = True,
    ssl_time_scale: Annotated[str, typer.Option(help="time-scaling range S0:S1 (t -> s·t; s < 1 makes "
                                                "motion faster)")] = "0.4:1.6",
    ssl_batch: Annotated[int, typer.Option(min=0, help="real windows per step (0: --batch)")] = 0,
    device: Annotated[str, typer.Option(help="auto (a GPU if torch sees one), cpu, cuda or cuda:N "
                                        "(under torchrun: each process its LOCAL_RANK's GPU)")] = "auto",
    precision: Annotated[Precision, typer.Option(help="fp32, or autocast in bf16 / fp16 (fp16 with "
                                                 "loss scaling); checkpoints stay fp32")] = Precision.fp32,
    workers: Annotated[Optional[int], typer.Option(min=0, help="worker processes that read and bin "
                                                   "the samples beside the compute (0: in the "
                                                   "training process) [half the cores, at most 8]")] = None,
    dsec_split: Annotated[Optional[float], typer.Option(min=0.05, max=0.95, help="train on this random "
                                                        "share of the windows (fixed seed) and validate "
                                                        "on the rest, as the paper splits DSEC 4:1 "
                                                        "(e.g. 0.8)")] = None,
    lr_drop_at: Annotated[int, typer.Option(min=0, help="a constant --lr, divided by 10 from this step "
                                            "on (the paper's recipe: 100000 of 110000), instead of "
                                            "warm-up + cosine (0)")] = 0,
) -> None:
    """Train EVA-Flow (L1 on the final flow, Adam, crop + flip) on samples streamed from disk;
    CPU or GPU; resumable; DDP under torchrun (docs/training.md)."""
    require_extra("train")
    if keep_best and not val and dsec_split is None:
        raise typer.BadParameter("--keep-best picks by the validation EPE: give --val or --dsec-split too")
    check_output(out, [*data, *(val or []), init, init_encoder, distill])
    # lazy: torch (the train extra) loads only when the command runs, not at every CLI start
    from evaedge.commands.training import run_training

    run_training(data=[str(p) for p in data], preset=preset, steps=steps, out=str(out), batch=batch,
                 lr=lr, crop=parse_crop(crop), bins=bins,
                 tau_us=duration_us(tau) if tau is not None else None,
                 val=[str(p) for p in val or []], ckpt_every=ckpt_every, resume=resume,
                 all_bins_loss=all_bins_loss, seed=seed, threads=threads,
                 init=str(init) if init else None,
                 init_encoder=str(init_encoder) if init_encoder else None, freeze_encoder=freeze_encoder,
                 keep_best=keep_best, ema=ema, loss=loss.value,
                 distill=str(distill) if distill else None, distill_weight=distill_weight,
                 time_limit_s=duration_us(time_limit) / 1e6 if time_limit else 0.0,
                 device=device, precision=precision.value, workers=workers, dsec_split=dsec_split,
                 lr_drop_at=lr_drop_at,
                 ssl=self_supervised_data(self_supervised, ssl_weight, ssl_start, ssl_end,
                                          split=ssl_split, augment=ssl_augment,
                                          time_scale=ssl_time_scale, batch=ssl_batch))

