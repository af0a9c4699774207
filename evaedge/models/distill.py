"""Distillation: blend a teacher model's flows into the training targets (`train --distill`).

A small preset cannot fit everything in the ground truth (e.g. the flow of pixels that got no
event, which only context predicts); a larger model's prediction is a target it can follow. The
training target becomes (1 − w)·F_gt + w·F_teacher at every ground-truth bin, the teacher run on
each step's crops beside the student (samples are streamed, so there is no stored set to blend
once; the teacher sees the student's crop, already flipped)."""

from __future__ import annotations

import torch

from evaedge.errors import EvaedgeError
from evaedge.models.checkpoint import load_checkpoint
from evaedge.models.config import ModelConfig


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
def blend_targets(teacher, bins: torch.Tensor, flows: torch.Tensor, gt_bins, weight: float) -> torch.Tensor:
    """(1 − weight)·flows + weight·the teacher's flows at gt_bins, for a batch of crops."""
    if not 0.0 <= weight <= 1.0:
        raise EvaedgeError(f"--distill-weight must lie in [0, 1], not {weight}")
    teacher.eval()
    predicted = teacher(bins)[:, list(gt_bins)].float()
    return (1.0 - weight) * flows + weight * predicted
