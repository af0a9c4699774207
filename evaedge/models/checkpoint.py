"""Checkpoints: torch.save of plain tensors + the config dict; loaded with weights_only=True.

Layout: {"format": "evaedge-checkpoint", "version": 1, "config": {...}, "meta": {...},
"model": {name: tensor}, and for training checkpoints "train": {"optimizer": ..., "step": ...}}.
A checkpoint is untrusted input: weights_only=True runs no pickled code.
"""

from __future__ import annotations

import os

import torch

from evaedge.errors import EvaedgeError
from evaedge.fileio import atomic_output
from evaedge.models.config import ModelConfig
from evaedge.models.evaflow import EvaFlow

FORMAT = "evaedge-checkpoint"
VERSION = 1


def save_checkpoint(path, model: EvaFlow, meta: dict | None = None, train_state: dict | None = None):
    """Write `model` (+ meta: preset, bins, tau_us, normalization, height, width, data, step)."""
    cfg = model.config
    full_meta = {"preset": cfg.name, "bins": cfg.bins, "tau_us": cfg.tau_us,
                 "normalization": cfg.normalization, "height": cfg.height, "width": cfg.width,
                 **(meta or {})}
    payload = {"format": FORMAT, "version": VERSION, "config": cfg.to_dict(), "meta": full_meta,
               "model": {k: v.detach().cpu().clone() for k, v in model.state_dict().items()}}
    if train_state is not None:
        payload["train"] = train_state
    with atomic_output(path) as tmp:
        torch.save(payload, tmp)


def read_checkpoint(path) -> dict:
    """The raw checkpoint dict, checked to be ours; EvaedgeError otherwise."""
    path = os.fspath(path)
    if not os.path.exists(path):
        raise EvaedgeError(f"{path}: no such file")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises several types for non-checkpoints
        raise EvaedgeError(f"{path}: not an evaedge checkpoint ({type(exc).__name__}: "
                           f"{str(exc).splitlines()[0][:120]})") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise EvaedgeError(f"{path}: not an evaedge checkpoint (no '{FORMAT}' format tag)")
    if data.get("version") != VERSION:
        raise EvaedgeError(f"{path}: checkpoint version {data.get('version')} is not {VERSION}")
    for key in ("config", "meta", "model"):
        if not isinstance(data.get(key), dict):
            raise EvaedgeError(f"{path}: checkpoint lacks its '{key}' entry")
    return data


def load_checkpoint(path) -> EvaFlow:
    """EvaFlow with the checkpoint's weights (strict names and shapes), `.config` and `.meta`."""
    data = read_checkpoint(path)
    config = ModelConfig.from_dict(data["config"], source=os.fspath(path))
    model = EvaFlow(config)
    _check_weights(path, model.state_dict(), data["model"])
    model.load_state_dict(data["model"], strict=True)
    model.meta = dict(data["meta"])
    model.eval()
    return model


def _check_weights(path, expected: dict, found: dict) -> None:
    """EvaedgeError naming missing, unexpected and mis-shaped tensors."""
    missing = sorted(set(expected) - set(found))
    unexpected = sorted(set(found) - set(expected))
    shapes = [f"{k} {tuple(found[k].shape)} != {tuple(expected[k].shape)}"
              for k in sorted(set(expected) & set(found))
              if not isinstance(found[k], torch.Tensor) or found[k].shape != expected[k].shape]
    problems = []
    for label, items in (("missing", missing), ("unexpected", unexpected), ("shape", shapes)):
        if items:
            problems.append(f"{label}: {', '.join(items[:5])}" + (" ..." if len(items) > 5 else ""))
    if problems:
        raise EvaedgeError(f"{os.fspath(path)}: weights do not match the config; " + "; ".join(problems))


def strip_checkpoint(src, dst) -> None:
    """Copy a training checkpoint without its optimizer state (for shipping: about 3× smaller)."""
    data = read_checkpoint(src)
    data.pop("train", None)
    with atomic_output(dst) as tmp:
        torch.save(data, tmp)
