"""Models embedded in the package (evaedge/assets/<name>.onnx), addressed by name (no torch).

`--model edge` means evaedge/assets/edge.onnx; anything with a path separator or an .onnx suffix
is a file path, as before.
"""

from __future__ import annotations

import os
from pathlib import Path

from evaedge.errors import EvaedgeError

ASSETS_DIR = Path(__file__).resolve().parents[1] / "assets"
DEFAULT_NAME = "default"


def embedded_models() -> dict[str, Path]:
    """{name: path} of the ONNX models shipped in evaedge/assets, sorted by name."""
    if not ASSETS_DIR.is_dir():
        return {}
    return {p.stem: p for p in sorted(ASSETS_DIR.glob("*.onnx")) if p.is_file()}


def is_model_name(model: str | os.PathLike) -> bool:
    """A bare name (no path separator, no .onnx suffix) names an embedded model."""
    text = os.fspath(model)
    return bool(text) and "/" not in text and os.sep not in text and not text.lower().endswith(".onnx")


def embedded_model_path(name: str) -> Path:
    """evaedge/assets/<name>.onnx; EvaedgeError listing the embedded names when there is none."""
    path = ASSETS_DIR / f"{name}.onnx"
    if path.is_file():
        return path
    names = ", ".join(embedded_models()) or "none in this build"
    raise EvaedgeError(f"{name}: no embedded model of that name (embedded: {names}); "
                       "pass a path to an .onnx file for any other model")
