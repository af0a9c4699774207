"""onnxruntime-only streaming runtime (no torch): Runtime (pure per-bin step), FlowStream (events in,
anytime flow out), the profiler and the recording pipeline behind `evaedge run`."""

from __future__ import annotations

import os
from pathlib import Path

from evaedge.errors import EvaedgeError
from evaedge.onnx.embedded import DEFAULT_NAME, embedded_model_path, is_model_name
from evaedge.onnx.metadata import DEFAULT_MODEL_FILE
from evaedge.runtime.session import Runtime
from evaedge.runtime.stream import FlowFrame, FlowStream

__all__ = ["Runtime", "FlowStream", "FlowFrame", "default_model_path", "resolve_model_path"]


def default_model_path() -> Path:
    """The embedded default model, `evaedge/assets/default.onnx` (dynamic H/W)."""
    return DEFAULT_MODEL_FILE


def resolve_model_path(model: str | os.PathLike | None) -> str:
    """`model` (a path, or an embedded model's name: `edge`, `default`), or the embedded default."""
    if model is not None and os.fspath(model) != DEFAULT_NAME:
        if is_model_name(model) and not os.path.isfile(model):
            return os.fspath(embedded_model_path(os.fspath(model)))
        return os.fspath(model)
    path = default_model_path()
    if not path.is_file():
        raise EvaedgeError(f"{path}: the embedded default model is not installed in this build; "
                           "pass --model M.onnx (make one with `evaedge export`)")
    return os.fspath(path)
