"""Training loop: Adam, L1 on the final flow (optionally on every bin), crop + flip, checkpoints
(the samples: stream.py, streamed from disk by DataLoader workers; the losses: supervised.py).

Runs on the CPU or a GPU (device.py: autocast in bf16/fp16, a GradScaler for fp16) and
data-parallel under `torchrun --nproc_per_node N` (DDP; gloo on CPU, nccl on GPU): every process
takes its shard of each step's samples, rank 0 writes checkpoints (device-free: every tensor on
the CPU) and shows progress. A step's samples depend on (seed, step) only, and the checkpoint keeps
the optimizer, the loss scaler and torch's random state, so `--resume` continues exactly.
"""

from __future__ import annotations

import copy
import math
import os
import time
from dataclasses import dataclass

import numpy as np
import torch

from evaedge.errors import EvaedgeError
from evaedge.models.checkpoint import read_checkpoint, save_checkpoint
from evaedge.models.config import ModelConfig
from evaedge.models.data import WindowIndex
from evaedge.models.device import autocast, check_precision, dist_info, grad_scaler, to_cpu
from evaedge.models.distill import blend_targets
from evaedge.models.evaflow import EvaFlow
from evaedge.models.selfsup_train import heldout_rfwl, joint_loss
from evaedge.models.stream import Batch, Shard, TrainSamples, collate, step_loader
from evaedge.models.supervised import final_epe, flow_loss
from evaedge.models.widen import can_widen, widen


@dataclass(frozen=True)
class TrainOptions:
    steps: int
    out: str
    batch: int = 4
    lr: float = 5e-4
    crop: tuple[int, int] = (128, 160)
    all_bins_loss: bool = False
    loss: str = "l1"  # supervised.FLOW_LOSSES: l1 (|du| + |dv|) or epe (the end-point error itself)
    ckpt_every: int = 500
    val_every: int = 0  # 0: at each checkpoint
    keep_best: bool = False  # also keep the checkpoint of the lowest validation EPE (best_path)
    resume: bool = False
    seed: int = 0
    warmup: int = 100
    data: tuple[str, ...] = ()
    time_limit_s: float = 0.0  # > 0: stop after this much training time; the schedule follows it
    init: str | None = None  # fine-tune: start from this checkpoint's weights (fresh optimizer)
    init_encoder: str | None = None  # transfer: the encoder's weights from this checkpoint (any preset)
    freeze_encoder: bool = False  # train the SMR levels and upsampler only
    ssl_data: tuple[str, ...] = ()  # self-supervised recordings (selfsup_train.py)
    ssl_weight: float = 1.0
    ssl_batch: int = 0  # real windows per step; 0: batch
    ssl_events: int = 30_000  # events per real window at most
    ssl_smooth: float = 0.1
    ssl_scored_bins: int = 0  # bins scored per step (0: all)
    distill: str | None = None  # a teacher checkpoint blended into the targets (distill.py)
    distill_weight: float = 0.5  # the teacher's share of the targets (with distill)
    ema: float = 0.0  # > 0: also keep an exponential moving average of the weights (this decay);
    # checkpoints, validation and --keep-best then hold the average (the raw weights resume)
    precision: str = "fp32"  # device.PRECISIONS: fp32, bf16 or fp16 (autocast)
    workers: int = 0  # DataLoader worker processes building the samples (0: in this process)
    lr_drop_at: int = 0  # > 0: a constant lr, divided by 10 from this step on (the paper's DSEC
    # recipe: 100 k steps at lr, then 10 k at lr/10), instead of warm-up + cosine


# --- the loop ----------------------------------------------------------------------------------

def progress_of(step: int, elapsed_s: float, opts: TrainOptions) -> float:
    """Fraction of the run done: by steps, or by time if a time limit comes first."""
    frac = (step - opts.warmup) / max(opts.steps - opts.warmup, 1)
    if opts.time_limit_s > 0:
        frac = max(frac, elapsed_s / opts.time_limit_s)
    return frac


def lr_at(step: int, opts: TrainOptions, elapsed_s: float = 0.0) -> float:
    """Linear warm-up, then cosine decay to 5 % of the base rate (over steps or the time limit);
    with lr_drop_at: the base rate, a tenth of it from that step on."""
    if opts.lr_drop_at > 0:
        return opts.lr if step < opts.lr_drop_at else opts.lr / 10
    if step < opts.warmup:
        return opts.lr * (step + 1) / opts.warmup
    frac = progress_of(step, elapsed_s, opts)
    return opts.lr * (0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * min(frac, 1.0))))


class Trainer:
    """Holds model, optimizer and data; `run()` trains to opts.steps from the current step."""

    def __init__(self, config: ModelConfig, train: WindowIndex | None, opts: TrainOptions,
                 val: WindowIndex | None = None, log=print, real=None, real_val=None,
                 device: torch.device | str = "cpu", teacher=None):
        self.opts, self.train, self.val, self.log = opts, train, val, log
        self.real, self.real_val = real, real_val  # RealEventPool / RealWindowSet: self-supervised
        self.device = torch.device(device)
        check_precision(opts.precision, self.device)
        self.rank, self.world = dist_info()
        torch.manual_seed(opts.seed)
        self.model = EvaFlow(config).to(self.device)
        self.teacher = teacher.to(self.device) if teacher is not None else None  # distill.py
        if opts.freeze_encoder:
            self.model.encoder.requires_grad_(False)
        self._trained = [p for p in self.model.parameters() if p.requires_grad]
        self.optimizer = torch.optim.Adam(self._trained, lr=opts.lr)
        self.scaler = grad_scaler(opts.precision, self.device)
        self.step, self.elapsed_s, self.history = 0, 0.0, []
        self.average: EvaFlow | None = None  # opts.ema: the moving average of self.model's weights
        self._start()
        self.net = self.model
        if self.world > 1:
            ids = [self.device.index] if self.device.type == "cuda" else None
            self.net = torch.nn.parallel.DistributedDataParallel(self.model, device_ids=ids)
        self.samples, self.shard = self._sampling(train, real)

    def _start(self):
        """Resume from opts.out, or start from --init / --init-encoder weights (or afresh)."""
        if self.opts.resume and os.path.exists(self.opts.out):
            self._resume()
            return
        if self.opts.init:
            self._init_from(self.opts.init)
        if self.opts.init_encoder:
            self._init_encoder_from(self.opts.init_encoder)
        self._start_average()

    def _sampling(self, train, real) -> tuple[TrainSamples, Shard]:
        """The samples and this process's share of each step: `batch` labelled windows (if any)
        and the real ones (ssl_batch, default batch)."""
        opts = self.opts
        labelled = train if train is not None and len(train) else None
        samples = TrainSamples(labelled, opts.crop, opts.seed, real, opts.ssl_events)
        shard = Shard(opts.batch if labelled is not None else 0,
                      (opts.ssl_batch or opts.batch) if real is not None else 0, self.rank, self.world)
        if not shard.batch and not shard.real_batch:
            raise EvaedgeError("no training data: give labelled data, --self-supervised recordings or both")
        return samples, shard

    def _load_weights(self, path: str, option: str, data: dict | None = None) -> dict:
        """The checkpoint at `path` (its weights loaded; `data`: already read), which must have
        this model's config."""
        data = read_checkpoint(path) if data is None else data
        if _config_of(data, path) != self.model.config:
            raise EvaedgeError(f"{path}: {option} checkpoint has a different model config "
                               f"(preset {data.get('meta', {}).get('preset')!r}, bins, τ or widths)")
        self.model.load_state_dict(data["model"], strict=True)
        return data

    def _init_from(self, path: str):
        """Weights of another checkpoint of the same architecture, or of the same one with
        narrower SMR levels (widened: evaedge.models.widen, the same flows); step, optimizer and
        schedule start afresh (a fine-tuning run)."""
        data = read_checkpoint(path)
        config = _config_of(data, path)
        if config is not None and config != self.model.config and can_widen(config, self.model.config):
            narrow = EvaFlow(config)
            narrow.load_state_dict(data["model"], strict=True)
            self.model.load_state_dict(widen(narrow, self.model.config).state_dict(), strict=True)
            self.log(f"widened {path}'s SMR levels (hidden {config.hidden} -> {self.model.config.hidden}, "
                     f"head {config.head} -> {self.model.config.head}): the same flows to start")
            return
        self._load_weights(path, "--init", data)

    def _init_encoder_from(self, path: str):
        """The encoder of another checkpoint (e.g. a larger preset's with the same encoder widths):
        a model whose SMR levels learn on features that already carry motion."""
        weights = read_checkpoint(path)["model"]
        encoder = {k[len("encoder."):]: v for k, v in weights.items() if k.startswith("encoder.")}
        own = self.model.encoder.state_dict()
        if encoder.keys() != own.keys() or any(encoder[k].shape != own[k].shape for k in own):
            raise EvaedgeError(f"{path}: --init-encoder checkpoint's encoder has other widths or "
                               f"blocks than preset {self.model.config.name!r}'s "
                               f"(enc_channels {self.model.config.enc_channels})")
        self.model.encoder.load_state_dict(encoder, strict=True)

    def _resume(self):
        data = self._load_weights(self.opts.out, "--resume")
        state = data.get("train") or {}
        self._start_average()  # the checkpoint's "model" (the average, if it kept one) ...
        if "raw_model" in state:  # ... and the raw weights that training continues from
            self.model.load_state_dict(state["raw_model"], strict=True)
        if "optimizer" in state:
            self.optimizer.load_state_dict(state["optimizer"])
        if "scaler" in state:
            self.scaler.load_state_dict(state["scaler"])
        if "torch_rng" in state:  # the self-supervised loss's jitter draws from it
            torch.set_rng_state(state["torch_rng"])
        self.step = int(state.get("step", data["meta"].get("step", 0)))
        self.elapsed_s = float(state.get("elapsed_s", 0.0))
        self.history = list(state.get("history", []))

    def batch_at(self, step: int) -> Batch:
        """Step `step`'s samples for this process, built here (the loader builds them in workers)."""
        return collate([self.samples[key] for key in self.shard.keys(step)])

    def loss(self, batch: Batch) -> torch.Tensor:
        """The step's loss, forward pass under autocast (the losses themselves in fp32)."""
        count = self._global_count if self.world > 1 else None
        with autocast(self.opts.precision, self.device):
            if self.real is not None:
                return joint_loss(self.net, self.opts, batch, self._gt_bins, self.real.tau_us,
                                  self.device, count)
            bins, gt, valid = (t.to(self.device, non_blocking=True) for t in batch.labelled)
            if self.teacher is not None:
                gt = blend_targets(self.teacher, bins, gt, self._gt_bins, self.opts.distill_weight)
            pred = self.net(bins).float()
        return flow_loss(pred, gt, valid, self._gt_bins, self.opts.all_bins_loss, self.opts.loss, count)

    @property
    def _gt_bins(self):
        return self.train.gt_bins if self.train is not None else ()

    def _global_count(self, local: torch.Tensor) -> torch.Tensor:
        """The valid pixels of every rank's batch / world: flow_loss's divisor under DDP."""
        total = local.detach().clone()
        torch.distributed.all_reduce(total)
        return total / self.world

    def train_step(self, batch: Batch | None = None) -> float:
        self.net.train()
        batch = self.batch_at(self.step) if batch is None else batch
        for group in self.optimizer.param_groups:
            group["lr"] = lr_at(self.step, self.opts, self.elapsed_s)
        loss = self.loss(batch)
        self.optimizer.zero_grad(set_to_none=True)
        self.scaler.scale(loss).backward()
        self.scaler.unscale_(self.optimizer)
        torch.nn.utils.clip_grad_norm_(self._trained, 1.0)
        self.scaler.step(self.optimizer)
        self.scaler.update()
        self.step += 1
        self._update_average()
        return float(loss.detach())

    # --- the weight average (--ema) ---

    def _start_average(self):
        if self.opts.ema > 0:
            self.average = copy.deepcopy(self.model).requires_grad_(False)

    @torch.no_grad()
    def _update_average(self):
        """average ← d·average + (1 − d)·weights, d ramping up to opts.ema over the first steps
        (an average of the first few steps' weights, not of the starting point alone)."""
        if self.average is None:
            return
        decay = min(self.opts.ema, (1 + self.step) / (10 + self.step))
        for avg, raw in zip(self.average.state_dict().values(), self.model.state_dict().values()):
            if avg.dtype.is_floating_point:
                avg.lerp_(raw, 1.0 - decay)
            else:
                avg.copy_(raw)

    @property
    def scored(self) -> EvaFlow:
        """The weights that are validated and saved: the average under --ema."""
        return self.average if self.average is not None else self.model

    def checkpoint(self, loss: float | None) -> dict:
        """Validate (if val data) and save atomically (rank 0 only); returns the logged record."""
        record = {"step": self.step, "loss": loss, "elapsed_s": round(self.elapsed_s, 1)}
        if self.val is not None and self.rank == 0:
            record["val_epe"] = final_epe(self.scored, self.val, workers=self.opts.workers)
        if self.real_val is not None and self.rank == 0:
            record["val_rfwl"] = heldout_rfwl(self.scored, self.real_val)
        self.history.append(record)
        if self.rank == 0:
            meta = {"data": list(self.opts.data), "step": self.step,
                    "train_seconds": round(self.elapsed_s, 1), "all_bins_loss": self.opts.all_bins_loss,
                    "flow_loss": self.opts.loss,
                    "crop": list(self.opts.crop), "batch": self.opts.batch * self.world,
                    "lr": self.opts.lr, "precision": self.opts.precision, "history": self.history,
                    **({"lr_drop_at": self.opts.lr_drop_at} if self.opts.lr_drop_at else {}),
                    **({"init": self.opts.init} if self.opts.init else {}),
                    **({"init_encoder": self.opts.init_encoder} if self.opts.init_encoder else {}),
                    **({"freeze_encoder": True} if self.opts.freeze_encoder else {}),
                    **({"ema": self.opts.ema} if self.average is not None else {}),
                    **({"distill": self.opts.distill, "distill_weight": self.opts.distill_weight}
                       if self.opts.distill else {}),
                    **({"self_supervised": list(self.opts.ssl_data), "ssl_weight": self.opts.ssl_weight}
                       if self.opts.ssl_data else {})}
            train_state = {"optimizer": to_cpu(self.optimizer.state_dict()), "step": self.step,
                           "elapsed_s": self.elapsed_s, "history": self.history,
                           "scaler": self.scaler.state_dict(), "torch_rng": torch.get_rng_state()}
            if self.average is not None:
                train_state["raw_model"] = to_cpu(self.model.state_dict())
            save_checkpoint(self.opts.out, self.scored, meta, train_state)
            if self.opts.keep_best and self._lowest_val_epe(record):
                save_checkpoint(best_path(self.opts.out), self.scored, meta, train_state)
                record["best"] = True
        return record

    def _lowest_val_epe(self, record: dict) -> bool:
        """Is this record's validation EPE the lowest of the run so far (resumed history too)?"""
        if "val_epe" not in record:
            return False
        return record["val_epe"] <= min(r["val_epe"] for r in self.history if "val_epe" in r)

    def run(self, on_step=None):
        """Train to opts.steps. on_step(step, loss, samples_per_s) after each step (rank 0)."""
        ema, t_last = None, time.perf_counter()
        loader = step_loader(self.samples, self.shard, self.step, self.opts.steps, self.opts.workers,
                             pin_memory=self.device.type == "cuda")
        for batch in loader:
            if self._out_of_time():
                break
            loss = self.train_step(batch)
            now = time.perf_counter()
            self.elapsed_s += now - t_last
            rate = (self.shard.batch or self.shard.real_batch) * self.world / max(now - t_last, 1e-9)
            t_last = now
            ema = loss if ema is None else 0.98 * ema + 0.02 * loss
            if on_step is not None and self.rank == 0:
                on_step(self.step, ema, rate)
            last = self.step == self.opts.steps or self._out_of_time()
            if self.step % self.opts.ckpt_every == 0 or last:
                record = self.checkpoint(ema)
                self.log(_format_record(record))
                t_last = time.perf_counter()  # validation time is not training time
            if last:
                break
        return self.history

    def _out_of_time(self) -> bool:
        """Under DDP all ranks must stop together: rank 0's clock decides."""
        if self.opts.time_limit_s <= 0:
            return False
        stop = torch.tensor([float(self.elapsed_s >= self.opts.time_limit_s)], device=self.device)
        if self.world > 1:
            torch.distributed.broadcast(stop, 0)
        return bool(stop.item())


def _config_of(data: dict, path: str) -> ModelConfig | None:
    """The checkpoint's config with today's defaults for fields added since it was written (an
    older checkpoint of the same architecture matches its preset)."""
    config = data.get("config")
    return ModelConfig.from_dict(config, source=path) if isinstance(config, dict) else None


def best_path(out: str) -> str:
    """--keep-best: where the checkpoint of the lowest validation EPE so far goes (OUT.best.pt)."""
    root, ext = os.path.splitext(out)
    return f"{root}.best{ext or '.pt'}"


def _format_record(r: dict) -> str:
    parts = [f"step {r['step']}", f"loss {r['loss']:.4f}" if r["loss"] is not None else "",
             f"val EPE {r['val_epe']:.3f}" + (" (best)" if r.get("best") else "") if "val_epe" in r else "",
             f"held-out RFWL {r['val_rfwl']:.3f}" if "val_rfwl" in r else "", f"{r['elapsed_s']:.0f} s"]
    return "  ".join(p for p in parts if p)
