"""Distillation: blend a teacher model's flows into the training targets (`train --distill`).

A small preset cannot fit everything in the ground truth (e.g. the flow of pixels that got no
event, which only context predicts); a larger model's prediction is a target it can follow. The
training target becomes (1 − w)·F_gt + w·F_teacher at every ground-truth bin, computed once on the
full frames (the teacher sees the whole scene, the student its crop) and written over the window
set's flows in place: no extra memory, and the loss, crops and flips need no change."""

from __future__ import annotations

import numpy as np
import torch

from evaedge.errors import EvaedgeError
from evaedge.models.checkpoint import load_checkpoint
from evaedge.models.config import ModelConfig
from evaedge.models.data import WindowSet
from evaedge.models.supervised import pad_to_multiple


def load_teacher(path: str, student: ModelConfig):
    """The teacher at `path`, which must bin events as the student does (bins, τ, normalisation)."""
    teacher = load_checkpoint(path)
    own = teacher.config
    if (own.bins, own.tau_us, own.normalization) != (student.bins, student.tau_us, student.normalization):
        raise EvaedgeError(f"{path}: --distill teacher bins events differently ({own.bins} bins of "
                           f"{own.tau_us} µs, {own.normalization} normalisation) than preset "
                           f"{student.name!r} ({student.bins} of {student.tau_us} µs, "
                           f"{student.normalization})")
    return teacher.eval()


@torch.no_grad()
def blend_teacher_flows(data: WindowSet, teacher, weight: float, batch: int = 4, progress=None) -> None:
    """data.flows ← (1 − weight)·data.flows + weight·teacher's flows at data.gt_bins, in place."""
    if not 0.0 <= weight <= 1.0:
        raise EvaedgeError(f"--distill-weight must lie in [0, 1], not {weight}")
    h, w = data.size
    bins = list(data.gt_bins)
    for start in range(0, len(data), batch):
        window = torch.from_numpy(data.bins[start:start + batch].astype(np.float32))
        predicted = teacher(pad_to_multiple(window))[:, bins, :, :h, :w].numpy()
        gt = data.flows[start:start + batch].astype(np.float32)
        data.flows[start:start + batch] = ((1.0 - weight) * gt + weight * predicted).astype(data.flows.dtype)
        if progress is not None:
            progress(min(start + batch, len(data)), len(data))
