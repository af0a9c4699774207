"""The export pipeline: trace -> simplify -> count MACs -> metadata -> write -> parity -> (int8).

Everything is written under temporary names; the output appears only once parity has passed.
"""

from __future__ import annotations

import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import onnx

from evaedge.contract import DEFAULT_SIZE_MULTIPLE, Contract, padded_size
from evaedge.errors import EvaedgeError
from evaedge.fileio import atomic_output
from evaedge.onnx.macs import GraphMacs, count_graph_macs
from evaedge.models import count_macs
from evaedge.export.checkpoint import load_for_export
from evaedge.export.metadata import build_contract, model_meta, write_metadata
from evaedge.export.onnx_export import MIN_OPSET, export_onnx
from evaedge.export.parity import FP32_TOLERANCE_PX, ParityReport, check_parity
from evaedge.export.quantize import quantize_step_graph
from evaedge.export.simplify import node_count, simplify
from evaedge.export.wrapper import StepGraph

PRECISIONS = ("fp32", "int8")
MACS_AGREEMENT = 0.02  # ONNX-graph count vs the PyTorch count


@dataclass
class ExportReport:
    path: Path
    contract: Contract
    height: int
    width: int
    opset: int
    simplifier: str
    nodes_before: int = 0
    nodes_after: int = 0
    export_s: float = 0.0
    simplify_s: float = 0.0
    parity_s: float = 0.0
    total_s: float = 0.0
    macs: GraphMacs | None = None
    torch_macs: int = 0
    parity: list[ParityReport] = field(default_factory=list)
    int8: object | None = None  # quantize.Int8Report

    @property
    def max_parity_px(self) -> float:
        return max(p.max_abs_px for p in self.parity)


def check_size(height: int, width: int, multiple: int = DEFAULT_SIZE_MULTIPLE) -> None:
    for name, size in (("height", height), ("width", width)):
        if size <= 0 or size % multiple:
            raise EvaedgeError(f"--{name} {size}: the step graph needs a positive multiple of {multiple}")


def _export_size(model, height, width, log) -> tuple[int, int]:
    """Given sizes must be multiples of 32; the default (training size) is padded up like the runtime."""
    meta = model_meta(model)
    trained = int(meta["height"]), int(meta["width"])
    if height is not None or width is not None:
        size = (height or trained[0], width or trained[1])
        check_size(*size)
        return size
    m = DEFAULT_SIZE_MULTIPLE
    padded = tuple(padded_size(s, m) for s in trained)
    if padded != trained:
        log(f"training size {trained[0]}x{trained[1]} padded to {padded[0]}x{padded[1]} "
            f"(a multiple of {m})")
    return padded


def _check_macs(report: "ExportReport", model) -> None:
    """The graph's count goes into the metadata; it must agree with the PyTorch count."""
    report.torch_macs = count_macs(model, report.height, report.width)
    if abs(report.macs.conv_macs - report.torch_macs) > MACS_AGREEMENT * report.torch_macs:
        raise EvaedgeError(f"{report.path}: MACs counted from the graph ({report.macs.conv_macs:,}) "
                           f"and by PyTorch ({report.torch_macs:,}) differ by more than 2%")


def export_model(model, out_path, *, height: int | None = None, width: int | None = None,
                 precision: str = "fp32", opset: int = 17, dynamic: bool = False,
                 calibration=None, simplifier: str = "onnxslim", checkpoint_sha256: str = "",
                 log: Callable[[str], None] = lambda _: None) -> ExportReport:
    """Export `model` (EvaFlow API: step/state_spec/initial_state/forward/meta) to `out_path`."""
    height, width = _export_size(model, height, width, log)
    if precision not in PRECISIONS:
        raise EvaedgeError(f"--precision {precision}: choose from {', '.join(PRECISIONS)}")
    if opset < MIN_OPSET:
        raise EvaedgeError(f"--opset {opset}: the step graph needs opset >= {MIN_OPSET} (GridSample)")
    model.eval()
    out_path = Path(out_path)
    report = ExportReport(out_path, None, height, width, opset, simplifier)
    start = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="evaedge-export-") as work, atomic_output(out_path) as tmp:
        proto = _trace_and_simplify(model, report, dynamic, log)
        report.macs = count_graph_macs(proto, height, width)
        _check_macs(report, model)
        meta = model_meta(model)
        report.contract = build_contract(
            model, height=height, width=width, dynamic=dynamic, precision="fp32",
            macs_per_step=report.macs.conv_macs, checkpoint_sha256=checkpoint_sha256,
            extra={"opset": opset, "training_resolution": f"{meta['height']}x{meta['width']}"})
        write_metadata(proto, report.contract)
        fp32_path = tmp if precision == "fp32" else Path(work) / "fp32.onnx"
        onnx.save(proto, str(fp32_path))
        _parity(model, fp32_path, report, dynamic, log)
        if precision == "int8":
            log("int8: calibrating and quantizing")
            report.int8 = quantize_step_graph(fp32_path, tmp, report.contract, height, width,
                                              calibration=calibration, work_dir=work)
            report.contract = report.int8.contract
    report.total_s = time.perf_counter() - start
    return report


def _trace_and_simplify(model, report: ExportReport, dynamic: bool, log) -> onnx.ModelProto:
    log(f"exporting the step graph at {report.height}x{report.width}"
        f"{' (dynamic H/W)' if dynamic else ''}, opset {report.opset}")
    t0 = time.perf_counter()
    proto = export_onnx(StepGraph(model), report.height, report.width, opset=report.opset,
                        dynamic=dynamic)
    t1 = time.perf_counter()
    report.nodes_before = node_count(proto)
    proto = simplify(proto, report.simplifier)
    report.nodes_after = node_count(proto)
    report.export_s, report.simplify_s = t1 - t0, time.perf_counter() - t1
    return proto


def _parity(model, path: Path, report: ExportReport, dynamic: bool, log) -> None:
    """fp32 parity at the export size, and for a dynamic graph at a second size too."""
    sizes = [(report.height, report.width)]
    if dynamic:
        sizes.append(_other_size(report.height, report.width))
    t0 = time.perf_counter()
    for height, width in sizes:
        log(f"parity at {height}x{width}")
        result = check_parity(model, path, height, width)
        report.parity.append(result)
        if not result.max_abs_px <= FP32_TOLERANCE_PX:  # also catches NaN
            raise EvaedgeError(
                f"{report.path}: parity failed at {height}x{width}: max |onnx - torch| = "
                f"{result.max_abs_px:.3e} px > {FP32_TOLERANCE_PX:g} px; nothing written")
    report.parity_s = time.perf_counter() - t0


def _other_size(height: int, width: int) -> tuple[int, int]:
    """A second, smaller size for checking a dynamic graph (cheaper than the first)."""
    m = DEFAULT_SIZE_MULTIPLE
    smaller = lambda s: max(2 * m, (s // 2) // m * m)  # noqa: E731
    h, w = smaller(height), smaller(width)
    return (h, w) if (h, w) != (height, width) else (height + m, width)


def export_step_graph(ckpt_path, out_path, *, height: int | None = None, width: int | None = None,
                      precision: str = "fp32", opset: int = 17, dynamic: bool = False,
                      calibration=None, simplifier: str = "onnxslim",
                      log: Callable[[str], None] = lambda _: None) -> ExportReport:
    """Load an evaedge checkpoint and export its per-bin step graph (see export_model)."""
    model, sha = load_for_export(ckpt_path)
    return export_model(model, out_path, height=height, width=width, precision=precision,
                        opset=opset, dynamic=dynamic, calibration=calibration,
                        simplifier=simplifier, checkpoint_sha256=sha, log=log)
