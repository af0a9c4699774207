"""`evaedge adapt RECORDING... --init CKPT --out CKPT`: fine-tune on unlabelled events (torch)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated, Optional

import typer

from evaedge.fileio import check_output
from evaedge.commands._common import (SensorOption, SizeOption, TopicOption, duration_us, parse_crop,
                                      reader_options, require_extra, self_supervised_data)
from evaedge.commands.export import export_checkpoint


def adapt(
    recordings: Annotated[list[Path], typer.Argument(help="unlabelled recordings, any format the readers "
                                                     "open (RAW, AEDAT 4, DAT, ECD text, DSEC h5, ...)")],
    init: Annotated[Path, typer.Option(help="checkpoint to start from (its preset, bins and τ are kept)")],
    out: Annotated[Path, typer.Option(help="adapted checkpoint (written atomically every --ckpt-every "
                                      "steps; --resume continues it)")],
    steps: Annotated[int, typer.Option(min=1, help="optimizer steps (total, also on --resume)")] = 300,
    time_limit: Annotated[Optional[str], typer.Option(help="stop after this much training time, e.g. "
                                                      "300s (the learning rate follows the clock)")] = None,
    crop: Annotated[str, typer.Option(help="random crop HxW (multiples of 32) inside the sensor")] = "128x160",
    batch: Annotated[int, typer.Option(min=1, help="real windows per step (per process)")] = 2,
    lr: Annotated[float, typer.Option(help="Adam learning rate (warm-up, then cosine to 5 %)")] = 1e-4,
    start: Annotated[Optional[str], typer.Option(help="adapt on the recordings from this time on "
                                                 "(duration from the first event, e.g. 0.2s)")] = None,
    end: Annotated[Optional[str], typer.Option(help="... up to this time; the part after it is held out "
                                               "and its RFWL shown at each checkpoint")] = None,
    mix_synth: Annotated[Optional[list[Path]], typer.Option(
        "--mix-synth", help="synth recording dirs: supervised batches (L1, every bin) mixed into each "
        "step, so the model keeps what synth taught it (repeat the option)")] = None,
    ssl_weight: Annotated[float, typer.Option(help="weight of the self-supervised loss")] = 1.0,
    ckpt_every: Annotated[int, typer.Option(min=1, help="checkpoint (and held-out RFWL) every K steps")] = 50,
    resume: Annotated[bool, typer.Option(help="continue from --out if it exists")] = False,
    seed: Annotated[int, typer.Option(help="random seed (batches)")] = 0,
    threads: Annotated[Optional[int], typer.Option(min=1, help="torch intra-op threads")] = None,
    topic: TopicOption = None,
    size: SizeOption = None,
    sensor: SensorOption = None,
    split: Annotated[Optional[float], typer.Option(min=0.05, max=0.95, help="adapt on the first share of "
                                                   "each recording, hold out the rest (instead of --end)")] = None,
    augment: Annotated[bool, typer.Option(help="augment the windows (time scaling and reversal, turns, "
                                          "mirrors, dropout, noise: docs/adapt.md)")] = True,
    time_scale: Annotated[str, typer.Option(help="time-scaling range S0:S1 (s < 1 makes motion faster)")] = "0.4:1.6",
    device: Annotated[str, typer.Option(help="auto (a GPU if torch sees one), cpu, cuda or cuda:N")] = "auto",
    workers: Annotated[Optional[int], typer.Option(min=0, help="worker processes that read and augment "
                                                   "the windows beside the compute [half the cores, "
                                                   "at most 8]")] = None,
    export: Annotated[Optional[Path], typer.Option(
        "--export", metavar="OUT.onnx", help="finish by exporting the adapted checkpoint as `evaedge export "
        "OUT_CKPT --dynamic -o OUT.onnx` does (any sensor size; extra `export`), for `evaedge run --model`")] = None,
) -> None:
    """Fine-tune a checkpoint on your own camera's unlabelled events with the self-supervised,
    time-dense contrast-maximisation loss (docs/adapt.md). Resumable; DDP under torchrun."""
    require_extra("export" if export else "train")
    inputs = [*recordings, *(mix_synth or []), init]
    check_output(out, inputs)
    if export is not None:  # checked now: a bad path must not surface after the training
        check_output(export, [*inputs, out])
    # lazy: torch (the train extra) loads only when the command runs, not at every CLI start
    from evaedge.models.checkpoint import read_checkpoint
    from evaedge.models.config import ModelConfig
    from evaedge.commands.training import run_training

    config = ModelConfig.from_dict(read_checkpoint(init)["config"], source=str(init))
    ssl = self_supervised_data(recordings, ssl_weight, start, end, reader_options(topic, size, sensor) or None,
                               split=split, augment=augment, time_scale=time_scale)
    run_training(data=[str(p) for p in mix_synth or []], preset=config.name, steps=steps, out=str(out),
                 batch=batch, lr=lr, crop=parse_crop(crop), bins=None, tau_us=None, val=[],
                 ckpt_every=ckpt_every, resume=resume, all_bins_loss=bool(mix_synth), seed=seed,
                 threads=threads, init=str(init), config=config, device=device, workers=workers,
                 time_limit_s=duration_us(time_limit) / 1e6 if time_limit else 0.0, ssl=ssl)
    if export is not None and int(os.environ.get("RANK", "0")) == 0:  # under torchrun: one export
        export_checkpoint(out, export, dynamic=True)
