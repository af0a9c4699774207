"""onnxruntime-only streaming runtime (no torch): Runtime (pure per-bin step), FlowStream (events in,
anytime flow out), the profiler and the recording pipeline behind `evaedge run`."""

from __future__ import annotations

import os
from pathlib import Path

from ..errors import EvaedgeError
from ..onnxmeta import DEFAULT_MODEL_FILE
from .session import Runtime
from .stream import FlowFrame, FlowStream

__all__ = ["Runtime", "FlowStream", "FlowFrame", "default_model_path", "resolve_model_path"]


def default_model_path() -> Path:
    """The embedded default model, `evaedge/assets/default.onnx` (dynamic H/W)."""
    return DEFAULT_MODEL_FILE


def resolve_model_path(model: str | os.PathLike | None) -> str:
    """`model`, or the embedded default; a clear error when the default is not installed."""
    if model is not None:
        return os.fspath(model)
    path = default_model_path()
    if not path.is_file():
        raise EvaedgeError(f"{path}: the embedded default model is not installed in this build; "
                           "pass --model M.onnx (make one with `evaedge export`)")
    return os.fspath(path)
