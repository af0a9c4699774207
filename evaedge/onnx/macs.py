"""Multiply-accumulates per step, counted from an ONNX graph itself (no torch; needs `onnx`).

Conv MACs are counted without bias (output elements × Cin/groups × kh × kw), the same convention as
torch's FlopCounterMode/2 and evaedge.models.count_macs. GridSample and Resize are not MACs; they
are listed separately with their output sizes. Symbolic dims ("H", "W/8") are resolved at the
given resolution; shapes come from ONNX shape inference, or, where it cannot see through the
graph, from one onnxruntime run at that size.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import onnx
import onnxruntime as ort

from evaedge.contract import INPUT_BIN, resolve_dim
from evaedge.errors import EvaedgeError
from evaedge.units import format_macs

CONV_OPS = ("Conv", "ConvTranspose", "QLinearConv", "ConvInteger")
MATMUL_OPS = ("MatMul", "Gemm", "QLinearMatMul", "MatMulInteger")
LISTED_OPS = ("GridSample", "Resize")
_WEIGHT_INPUT = {"QLinearConv": 3}  # index of the weight input; 1 for the others


@dataclass(frozen=True)
class OpSize:
    name: str
    op_type: str
    shape: tuple[int, ...]

    @property
    def elements(self) -> int:
        return math.prod(self.shape)


@dataclass
class GraphMacs:
    height: int
    width: int
    conv_macs: int = 0
    convs: int = 0
    matmul_macs: int = 0
    listed: list[OpSize] = field(default_factory=list)  # GridSample / Resize outputs

    def count(self, op_type: str) -> int:
        return sum(1 for op in self.listed if op.op_type == op_type)

    def summary(self) -> str:
        parts = [f"{format_macs(self.conv_macs)} in {self.convs} convs at {self.height}x{self.width}"]
        if self.matmul_macs:
            parts.append(f"{self.matmul_macs / 1e6:.1f} MMAC in MatMul/Gemm")
        for op in LISTED_OPS:
            ops = [o for o in self.listed if o.op_type == op]
            if ops:
                parts.append(f"{len(ops)} {op} ({sum(o.elements for o in ops) / 1e6:.2f} M outputs)")
        return "; ".join(parts)


def count_graph_macs(model, height: int | None = None, width: int | None = None) -> GraphMacs:
    """MACs of one step of `model` (ModelProto or path) at height × width (default: its fixed size)."""
    if not isinstance(model, onnx.ModelProto):
        model = _load(model)
    height, width = _size(model, height, width)
    fixed = _fix_input_dims(model, height, width)
    shapes = _inferred_shapes(fixed)
    nodes = [n for n in fixed.graph.node if n.op_type in CONV_OPS + MATMUL_OPS + LISTED_OPS]
    missing = {name for n in nodes for name in _needed(n) if not _known(shapes.get(name))}
    if missing:
        shapes.update(_runtime_shapes(fixed, sorted(missing)))
    return _tally(nodes, shapes, height, width)


def _load(path):
    try:
        return onnx.load(str(path), load_external_data=False)
    except Exception as exc:  # onnx raises DecodeError/ValueError/OSError for bad files
        raise EvaedgeError(f"{path}: not a readable ONNX file ({type(exc).__name__})") from None


def _size(model, height, width) -> tuple[int, int]:
    """The graph's own H×W from the `bin` input; a fixed graph counts only at its size."""
    dims = next((i.type.tensor_type.shape.dim for i in model.graph.input if i.name == INPUT_BIN), [])
    own = [d.dim_value if d.HasField("dim_value") else None for d in dims][2:4]
    if len(own) == 2 and None not in own:
        if (height, width) not in ((None, None), tuple(own)):
            raise EvaedgeError(f"the graph is fixed at {own[0]}x{own[1]}, not {height}x{width}")
        return own[0], own[1]
    if height is None or width is None:
        raise EvaedgeError("a graph with symbolic H/W needs a height and width to count MACs")
    return height, width


def _fix_input_dims(model, height: int, width: int):
    """Copy of `model` whose graph inputs have concrete dims ("W/8" -> width // 8)."""
    fixed = onnx.ModelProto()
    fixed.CopyFrom(model)
    del fixed.graph.value_info[:]
    for value in list(fixed.graph.input) + list(fixed.graph.output):
        for dim in value.type.tensor_type.shape.dim:
            if dim.HasField("dim_param"):
                dim.dim_value = resolve_dim(dim.dim_param, height, width)
    return fixed


def _inferred_shapes(model) -> dict[str, tuple | None]:
    try:
        inferred = onnx.shape_inference.infer_shapes(model, data_prop=True)
    except Exception:  # shape inference is best effort: the runtime fallback covers the rest
        inferred = model
    graph = inferred.graph
    shapes = {init.name: tuple(init.dims) for init in graph.initializer}
    for value in list(graph.input) + list(graph.value_info) + list(graph.output):
        tensor = value.type.tensor_type
        if tensor.HasField("shape"):
            shapes[value.name] = tuple(
                d.dim_value if d.HasField("dim_value") else None for d in tensor.shape.dim)
    return shapes


def _needed(node) -> list[str]:
    if node.op_type in CONV_OPS:
        return [node.input[_WEIGHT_INPUT.get(node.op_type, 1)], node.output[0], node.input[0]]
    if node.op_type in MATMUL_OPS:
        return [node.input[0], node.input[1 if node.op_type != "QLinearMatMul" else 3]]
    return [node.output[0]]


def _known(shape) -> bool:
    return shape is not None and all(isinstance(d, int) and d > 0 for d in shape)


def _runtime_shapes(model, names: list[str]) -> dict[str, tuple]:
    """Shapes of intermediate tensors from one onnxruntime run on zeros."""
    probe = onnx.ModelProto()
    probe.CopyFrom(model)
    graph_outputs = {o.name for o in probe.graph.output}
    for name in names:
        if name not in graph_outputs:
            probe.graph.output.append(onnx.helper.make_empty_tensor_value_info(name))
    options = ort.SessionOptions()
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_DISABLE_ALL
    session = ort.InferenceSession(probe.SerializeToString(), options,
                                   providers=["CPUExecutionProvider"])
    feeds = {i.name: np.zeros(i.shape, dtype=np.float32) for i in session.get_inputs()}
    outputs = session.run(names, feeds)
    return {name: tuple(out.shape) for name, out in zip(names, outputs)}


def _tally(nodes, shapes, height: int, width: int) -> GraphMacs:
    macs = GraphMacs(height, width)
    for node in nodes:
        if node.op_type in CONV_OPS:
            weight = shapes[node.input[_WEIGHT_INPUT.get(node.op_type, 1)]]
            # Conv: each output element costs Cin/g·kh·kw; ConvTranspose: each input element does.
            anchor = node.input[0] if node.op_type == "ConvTranspose" else node.output[0]
            macs.conv_macs += math.prod(shapes[anchor]) * math.prod(weight[1:])
            macs.convs += 1
        elif node.op_type in MATMUL_OPS:
            a, b = (shapes[name] for name in _needed(node))
            trans_b = any(at.name == "transB" and at.i for at in node.attribute)
            macs.matmul_macs += math.prod(a) * (b[0] if trans_b else b[-1])
        else:
            macs.listed.append(OpSize(node.name, node.op_type, tuple(shapes[node.output[0]])))
    return macs

