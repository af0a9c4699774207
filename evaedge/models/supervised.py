"""Supervised flow training pieces shared by the training loop (train.py) and the joint
self-supervised step (selfsup_train.py): the flow loss and the final-bin EPE that validation
reports (over windows streamed from disk: stream.py)."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from evaedge.contract import DEFAULT_SIZE_MULTIPLE
from evaedge.models.data import WindowIndex
from evaedge.models.stream import whole_windows

FLOW_LOSSES = ("l1", "epe")


# --- the loss ---------------------------------------------------------------------------------

def flow_loss(pred, gt, valid, gt_bins, all_bins: bool, kind: str = "l1", count=None):
    """Mean over valid pixels of the flow error on the last bin or all GT bins: |F − F_gt|_1 (u and
    v summed: "l1") or |F − F_gt|_2 (the end-point error the benchmarks report: "epe").
    count(local valid count) -> the divisor (under DDP: the global count / world size, so that the
    ranks' averaged gradients are the whole batch's)."""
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
    pixels = mask.sum() if count is None else count(mask.sum())
    return (err * mask).sum() / pixels.clamp(min=1.0)


# --- evaluation --------------------------------------------------------------------------------

def pad_to_multiple(bins: torch.Tensor, multiple: int = DEFAULT_SIZE_MULTIPLE) -> torch.Tensor:
    """Zero-pad H, W (bottom/right) up to multiples of the contract's size multiple, as the runtime does."""
    h, w = bins.shape[-2:]
    return F.pad(bins, (0, -w % multiple, 0, -h % multiple))


@torch.no_grad()
def final_epe(model, data: WindowIndex, batch: int = 4, workers: int = 0) -> float:
    """Mean final-bin EPE over valid pixels of all windows (full frames, padded to the size
    multiple), streamed from disk."""
    model.eval()
    device = next(model.parameters()).device
    total, count = 0.0, 0
    h, w = data.size
    for bins, flows, valid in whole_windows(data, batch, workers):
        pred = model(pad_to_multiple(bins.to(device)))[:, -1, :, :h, :w].float().cpu()
        epe = torch.linalg.vector_norm(pred - flows[:, -1], dim=1)
        total += float(epe[valid[:, -1]].sum())
        count += int(valid[:, -1].sum())
    return total / max(count, 1)
