"""Supervised flow training pieces shared by the training loop (train.py) and the joint
self-supervised step (selfsup_train.py): batches of labelled windows, the flow loss, and the
final-bin EPE that validation reports."""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from evaedge.contract import DEFAULT_SIZE_MULTIPLE
from evaedge.errors import EvaedgeError
from evaedge.models.data import WindowSet

FLOW_LOSSES = ("l1", "epe")


# --- batches ----------------------------------------------------------------------------------

def sample_batch(data: WindowSet, batch: int, crop, rng: np.random.Generator):
    """Random windows, random crop (multiple of 32), horizontal flip with u negated."""
    h, w = data.size
    ch, cw = crop
    if ch > h or cw > w:
        raise EvaedgeError(f"crop {ch}x{cw} is larger than the data ({h}x{w})")
    idx = rng.integers(0, len(data), batch)
    bins, flows, valid = [], [], []
    for k in idx:
        y0, x0 = rng.integers(0, h - ch + 1), rng.integers(0, w - cw + 1)
        b = data.bins[k, :, y0:y0 + ch, x0:x0 + cw].astype(np.float32)
        f = data.flows[k, :, :, y0:y0 + ch, x0:x0 + cw].astype(np.float32)
        v = data.valid[k, :, y0:y0 + ch, x0:x0 + cw]
        if rng.random() < 0.5:
            b, f, v = b[..., ::-1], f[..., ::-1] * np.array([-1, 1], np.float32)[:, None, None], v[..., ::-1]
        bins.append(b), flows.append(f), valid.append(v)
    return (torch.from_numpy(np.ascontiguousarray(np.stack(bins))),
            torch.from_numpy(np.ascontiguousarray(np.stack(flows))),
            torch.from_numpy(np.ascontiguousarray(np.stack(valid))))


# --- the loss ---------------------------------------------------------------------------------

def flow_loss(pred, gt, valid, gt_bins, all_bins: bool, kind: str = "l1"):
    """Mean over valid pixels of the flow error on the last bin or all GT bins: |F − F_gt|_1 (u and
    v summed: "l1") or |F − F_gt|_2 (the end-point error the benchmarks report: "epe")."""
    if not all_bins:
        pred, gt, valid = pred[:, -1:], gt[:, -1:], valid[:, -1:]
    else:
        pred = pred[:, list(gt_bins)]
    diff = pred - gt
    if kind == "l1":
        err = diff.abs().sum(dim=2)
    elif kind == "epe":
        err = torch.sqrt(diff.square().sum(dim=2) + 1e-8)  # + ε: a finite gradient at zero error
    else:
        raise ValueError(f"unknown flow loss {kind!r}: use one of {', '.join(FLOW_LOSSES)}")
    mask = valid.to(err.dtype)
    return (err * mask).sum() / mask.sum().clamp(min=1.0)


# --- evaluation --------------------------------------------------------------------------------

def pad_to_multiple(bins: torch.Tensor, multiple: int = DEFAULT_SIZE_MULTIPLE) -> torch.Tensor:
    """Zero-pad H, W (bottom/right) up to multiples of the contract's size multiple, as the runtime does."""
    h, w = bins.shape[-2:]
    return F.pad(bins, (0, -w % multiple, 0, -h % multiple))


@torch.no_grad()
def final_epe(model, data: WindowSet, batch: int = 4) -> float:
    """Mean final-bin EPE over valid pixels of all windows (full frames, padded to the size multiple)."""
    model.eval()
    total, count = 0.0, 0
    h, w = data.size
    for s in range(0, len(data), batch):
        bins = torch.from_numpy(data.bins[s:s + batch].astype(np.float32))
        pred = model(pad_to_multiple(bins))[:, -1, :, :h, :w]
        gt = torch.from_numpy(data.flows[s:s + batch, -1].astype(np.float32))
        valid = torch.from_numpy(data.valid[s:s + batch, -1])
        epe = torch.linalg.vector_norm(pred - gt, dim=1)
        total += float(epe[valid].sum())
        count += int(valid.sum())
    return total / max(count, 1)
