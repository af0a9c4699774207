"""One training step's loss when self-supervised (real) windows join the batch — the code path
shared by `evaedge train ... --self-supervised REC` and `evaedge adapt` (both draw their real
windows through the streaming dataset of stream.py).

Supervised synth windows (L1 on the final or every bin) and unlabelled windows (the contrast loss
of selfsup.py) go through ONE forward pass (concatenated on the batch axis: same crop), so DDP sees
each parameter used once per step: loss = L1(synth) + ssl_weight · selfsup(real).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import torch

from evaedge.errors import EvaedgeError
from evaedge.events import open_events
from evaedge.evaluation.events_report import best_global_shift
from evaedge.evaluation.metrics import rfwl
from evaedge.models.realdata import RealWindowSet, load_real_windows
from evaedge.models.realpool import AugmentPolicy, RealEventPool
from evaedge.models.selfsup import EventBatch, selfsup_loss
from evaedge.models.stream import Batch
from evaedge.models.supervised import flow_loss, pad_to_multiple


def joint_loss(net, opts, batch: Batch, gt_bins, tau_us: int, device, count=None) -> torch.Tensor:
    """L1 on the batch's labelled windows (if any) + ssl_weight · the self-supervised loss on its
    real windows (one forward pass over both). count: flow_loss's divisor (DDP)."""
    parts = [batch.real_bins] if batch.labelled is None else [batch.labelled[0], batch.real_bins]
    flows = net(torch.cat(parts).to(device, non_blocking=True))
    n_sup = 0 if batch.labelled is None else len(batch.labelled[0])
    events = EventBatch.from_lists(batch.real_events, tau_us).to(device)
    loss = opts.ssl_weight * selfsup_loss(flows[n_sup:].float(), events, opts.ssl_smooth,
                                          scored_bins=opts.ssl_scored_bins)
    if batch.labelled is not None:
        _, gt, valid = (t.to(device, non_blocking=True) for t in batch.labelled)
        loss = loss + flow_loss(flows[:n_sup].float(), gt, valid, gt_bins, opts.all_bins_loss,
                                opts.loss, count)
    return loss


def _heldout_picks(data: RealWindowSet, max_windows: int) -> np.ndarray:
    """The held-out windows scored: up to max_windows, evenly spread."""
    return np.unique(np.linspace(0, len(data) - 1, min(max_windows, len(data))).astype(int))


@torch.no_grad()
def heldout_rfwl(model, data: RealWindowSet, max_windows: int = 16) -> float:
    """Mean final-bin RFWL (nearest-pixel vote) of the model over up to max_windows held-out windows
    (evenly spread), full sensor, zero-padded to multiples of 32."""
    model.eval()
    device = next(model.parameters()).device
    scores = []
    for k in _heldout_picks(data, max_windows):
        win = data.windows[int(k)]
        n, h, w = win.bins.shape
        bins = torch.from_numpy(win.bins.astype(np.float32))[None].to(device)
        flow = model(pad_to_multiple(bins))[0, -1, :, :h, :w].float().cpu().numpy()
        window_us = (n - 1) * data.tau_us
        score = rfwl(win.x, win.y, win.t_us.astype(np.int64), win.p, flow, t0_us=0, t1_us=window_us,
                     height=h, width=w, vote="nearest")
        if np.isfinite(score):
            scores.append(score)
    model.train()
    return float(np.mean(scores)) if scores else float("nan")


def heldout_shift_rfwl(data: RealWindowSet, max_windows: int = 16, radius: int = 10) -> float:
    """Mean RFWL of the best global integer shift (evaluation/events_report.py) on the windows
    heldout_rfwl scores: the learning-free peer an adapted model should beat. It does not depend on
    the model: compute it once."""
    scores = []
    for k in _heldout_picks(data, max_windows):
        win = data.windows[int(k)]
        n, h, w = win.bins.shape
        score, _ = best_global_shift(win.x, win.y, win.t_us.astype(np.int64), win.p, t0_us=0,
                                     t1_us=(n - 1) * data.tau_us, height=h, width=w, radius=radius)
        if np.isfinite(score):
            scores.append(score)
    return float(np.mean(scores)) if scores else float("nan")


@dataclass(frozen=True)
class HeldoutVerdict:
    """The held-out RFWL at the start of a run (`start`, at `start_step`) and at its end, beside
    the global shift's and zero flow's (1.0) on the same windows."""

    start: float
    shift: float
    start_step: int = 0
    end: float | None = None
    end_step: int | None = None

    def finished(self, end: float, end_step: int) -> "HeldoutVerdict":
        return replace(self, end=end, end_step=end_step)

    def line(self) -> str:
        """'held-out RFWL 1.583 → 1.674, +5.7 %; global shift 1.821, zero flow 1.000: ...'."""
        steps = "" if self.start_step == 0 else f" (from step {self.start_step})"
        references = f"global shift {self.shift:.3f}, zero flow 1.000"
        if self.end is None:
            return f"held-out RFWL {self.start:.3f} at step {self.start_step}; {references}"
        change = 100 * (self.end - self.start) / self.start
        return (f"held-out RFWL {self.start:.3f} → {self.end:.3f}, {change:+.1f} %{steps}; {references}: "
                f"{self._judgement()}")

    def _judgement(self) -> str:
        trend = "sharper than at the start" if self.end > self.start else "no sharper than at the start"
        if self.end > self.shift:
            return f"{trend}, and above the global shift"
        return f"{trend}, still below the global shift"


@dataclass(frozen=True)
class SelfSupData:
    """The self-supervised side of a training run: recordings, time span, held-out span, options.

    split (a share, e.g. 0.62): each recording trains on its first `split` of time and holds out
    the rest, whatever its length; otherwise start_us / end_us (durations from the first event)."""

    recordings: tuple[str, ...]
    start_us: int | None = None  # durations from each recording's first event
    end_us: int | None = None
    heldout: tuple[str, ...] = ()  # recordings scored by held-out RFWL at each checkpoint
    heldout_start_us: int | None = None
    heldout_end_us: int | None = None
    split: float | None = None
    weight: float = 1.0
    batch: int = 0
    events: int = 30_000
    smooth: float = 0.1
    scored_bins: int = 4  # the last bin + 3 random ones per step: ~3x faster than all 10 (bench)
    reader_kwargs: dict | None = None  # passed to open_events (e.g. a ROS topic)
    policy: AugmentPolicy = AugmentPolicy()

    def options(self) -> dict:
        return dict(ssl_data=self.recordings, ssl_weight=self.weight, ssl_batch=self.batch,
                    ssl_events=self.events, ssl_smooth=self.smooth, ssl_scored_bins=self.scored_bins)

    def _spans(self, path: str) -> tuple[tuple, tuple]:
        """((start, end) trained on, (start, end) held out) of one recording, durations in µs."""
        if self.split is None:
            return (self.start_us, self.end_us), (self.heldout_start_us, self.heldout_end_us)
        with open_events(path, **(self.reader_kwargs or {})) as src:
            cut = int(self.split * (src.t_end_us - src.t_start_us))
        return (None, cut), (cut, None)

    def load(self, console, config, crop) -> tuple[RealEventPool, RealWindowSet | None]:
        """(the training pool, held-out windows or None), crop checked against every sensor."""
        spans = {path: self._spans(path) for path in dict.fromkeys(self.recordings + self.heldout)}
        pool = RealEventPool(bins=config.bins, tau_us=config.tau_us, normalize=config.normalization,
                             policy=self.policy)
        for path in self.recordings:
            (start, end), _ = spans[path]
            pool.add(path, start, end, self.reader_kwargs)
        pool.check_crop(crop)
        heldout = RealWindowSet(tau_us=config.tau_us)
        for path in self.heldout:  # a recording too short to leave a held-out part is only trained on
            _, (start, end) = spans[path]
            try:
                heldout.windows += load_real_windows(
                    [path], bins=config.bins, tau_us=config.tau_us, normalize=config.normalization,
                    start_us=start, end_us=end, reader_kwargs=self.reader_kwargs).windows
            except EvaedgeError as exc:
                console.print(f"no held-out windows: {exc}")
        heldout = heldout if len(heldout) else None
        seconds = sum(r.span_us for r in pool.recordings) / 1e6
        augmented = ", augmented" if self.policy != AugmentPolicy.none() else ""
        console.print(f"self-supervised: {seconds:.2f} s of events from {len(pool)} recording(s), "
                      f"windows drawn at any offset{augmented}"
                      + (f"; {len(heldout)} held-out windows" if heldout else ""))
        return pool, heldout
