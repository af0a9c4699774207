"""Loading a checkpoint for export: one clear EvaedgeError for anything that is not ours."""

from __future__ import annotations

from pathlib import Path

from evaedge.errors import EvaedgeError
from evaedge.export.metadata import file_sha256
from evaedge.models import load_checkpoint


def load_for_export(path) -> tuple[object, str]:
    """(model in eval mode, sha256 of the checkpoint file)."""
    path = Path(path)
    if not path.is_file():
        raise EvaedgeError(f"{path}: no such checkpoint file")
    try:
        model = load_checkpoint(path)
    except EvaedgeError:
        raise
    except Exception as exc:  # torch.load raises many types for corrupt or foreign files
        raise EvaedgeError(f"{path}: not a readable evaedge checkpoint ({type(exc).__name__})") from None
    return model.eval(), file_sha256(path)
