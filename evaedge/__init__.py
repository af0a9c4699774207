"""evaedge: ONNX export and edge deployment of EVA-Flow (event-camera anytime optical flow).

Importing this package never imports torch; the PyTorch parts live in `evaedge.models` and
`evaedge.export` (extras `train` / `export`).
"""

__version__ = "0.1.0"

from evaedge.errors import EvaedgeError  # noqa: E402

__all__ = ["EvaedgeError", "__version__"]
