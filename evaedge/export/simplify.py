"""Graph simplification (constant folding, fusion, dead-node removal) with onnxslim or onnxsim.

onnxslim is the default: its graphs were never slower than onnxsim's where benchmarks/bench_export.py
measured both, and it handles symbolic H/W.
"""

from __future__ import annotations

import onnx

from evaedge.errors import EvaedgeError

BACKENDS = ("onnxslim", "onnxsim", "none")


def node_count(model: onnx.ModelProto) -> int:
    return len(model.graph.node)


def simplify(model: onnx.ModelProto, backend: str = "onnxslim") -> onnx.ModelProto:
    """A simplified copy of `model`; I/O names and shapes are kept."""
    if backend == "none":
        return model
    # lazy: each simplifier takes seconds to import; only the one asked for loads
    if backend == "onnxslim":
        import onnxslim
        return onnxslim.slim(model)
    if backend == "onnxsim":
        import onnxsim
        simplified, ok = onnxsim.simplify(model)
        if not ok:
            raise EvaedgeError("onnxsim: the simplified graph failed its own check")
        return simplified
    raise EvaedgeError(f"unknown simplifier {backend!r} (choose from {', '.join(BACKENDS)})")
