"""torch -> ONNX for the step graph: one self-contained file, fixed or symbolic H/W (torch)."""

from __future__ import annotations

import io
import warnings

import onnx
import torch

from evaedge.errors import EvaedgeError
from evaedge.export.wrapper import StepGraph

MIN_OPSET = 16  # GridSample


def export_onnx(graph: StepGraph, height: int, width: int, *, opset: int = 17,
                dynamic: bool = False, exporter: str = "torchscript") -> onnx.ModelProto:
    """Trace `graph` at height × width. TorchScript is the default: ~10× faster to export here."""
    if opset < MIN_OPSET:
        raise EvaedgeError(f"opset {opset}: the step graph needs opset >= {MIN_OPSET} (GridSample)")
    args = graph.example_inputs(height, width)
    names = dict(input_names=graph.input_names(), output_names=graph.output_names())
    graph.eval()
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # tracer warnings about shape-as-int are expected here
        if exporter == "dynamo":
            return _export_dynamo(graph, args, names, opset, dynamic)
        buffer = io.BytesIO()
        torch.onnx.export(graph, args, buffer, opset_version=opset, dynamo=False,
                          do_constant_folding=True,
                          dynamic_axes=graph.dynamic_axes() if dynamic else None, **names)
    return onnx.load_from_string(buffer.getvalue())


def _export_dynamo(graph, args, names, opset, dynamic) -> onnx.ModelProto:
    """The dynamo exporter, fixed size only, kept for comparison (benchmarks/bench_export.py)."""
    if dynamic:
        raise EvaedgeError("the dynamo exporter is wired for fixed sizes only; use torchscript")
    program = torch.onnx.export(graph, args, opset_version=opset, dynamo=True,
                                external_data=False, **names)
    return program.model_proto
