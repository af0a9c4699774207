"""int8: onnxruntime static QDQ of the ConvGRU convs, calibrated on real UVG bins through the step loop.

Activations QUInt8 and weights QInt8 (per channel): the only combination whose convs onnxruntime
fuses on x86 (signed activations made the model slower here). Calibration feeds are the inputs the
fp32 graph sees in a real rollout (evolving states, not zero states), over moving-camera bins and
still-camera bins (a still background sees noise events only; int8 must not turn it into flow).

The recipe was chosen per layer (benchmarks/bench_int8.py, docs/int8.md, default model): only the
ConvGRU gate and candidate convs of every level but the coarsest are quantized (where int8 is both
faster and harmless); the encoder, the flow heads, the upsampler and the coarsest level stay fp32
(int8 was no faster there, the input conv slower, and encoder/candidate convs under MinMax ranges put
0.16 px of flow on a still background). Ranges are the 99.99th percentile of the calibration values,
not their min/max: a GRU input concatenates the hidden state (|h| <= 1) with correlation values up
to ~23 (p99.99 ~2.3), and a min/max range quantized h in steps of 0.1.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import onnx
from onnxruntime.quantization import CalibrationMethod, QuantFormat, QuantType, quantize_static

from evaedge.contract import Contract
from evaedge.errors import EvaedgeError
from evaedge.export.calibration import recording_bins, still_bins, synth_bins
from evaedge.export.metadata import write_metadata
from evaedge.runtime import Runtime
from evaedge.export.parity import iter_steps, rollout, window_resets
from evaedge.export.timing import step_latency_ms

OP_TYPES = ("Conv",)
CALIBRATION_BINS = 60  # measured: MinMax ranges from 1 window were 3-4x worse than from 60 bins
STILL_BINS = 40  # still-camera bins added to every calibration
PERCENTILE = 99.99  # measured: 99.999 and MinMax left more still-background flow (docs/int8.md)
STILL_DILATION_PX = 8  # "still" pixels: no event within this distance during the window


def calibration_windows(bins_per_window: int, bins: int = CALIBRATION_BINS) -> int:
    return max(2, -(-bins // (bins_per_window - 1)))


def _level(name: str) -> int | None:
    found = re.search(r"/levels\.(\d+)/", name)
    return int(found.group(1)) if found else None


def int8_convs(model: onnx.ModelProto) -> list[str]:
    """The convs the recipe quantizes: the ConvGRU convs of every level but the coarsest
    (levels.0, 1/32), or of the only level; every other conv stays fp32."""
    gru = [n.name for n in model.graph.node if n.op_type == "Conv" and "/gru/" in n.name
           and _level(n.name) is not None]
    levels = sorted({_level(n) for n in gru})
    return [n for n in gru if len(levels) == 1 or _level(n) != levels[0]]


@dataclass(frozen=True)
class Int8Report:
    contract: Contract
    source: str
    calibration_bins: int
    eval_bins: int
    mean_error_px: float  # mean over the window's bins of the EPE int8 vs fp32
    last_error_px: float  # the same at the window's last bin (its final flow)
    fp32_mean_flow_px: float
    fp32_ms: float  # median step, CPU time of one thread (robust to other load on the machine)
    int8_ms: float
    still_fp32_px: float = 0.0  # mean |flow| on a still background (still-camera window), fp32
    still_int8_px: float = 0.0  # ... int8
    int8_convs: tuple = ()
    convs: int = 0

    @property
    def speed_ratio(self) -> float:
        return self.fp32_ms / self.int8_ms

    def line(self) -> str:
        return (f"int8 ({len(self.int8_convs)} of {self.convs} convs; the rest fp32) vs fp32 over a "
                f"{self.eval_bins}-bin window: EPE mean {self.mean_error_px:.4f} px, "
                f"last bin {self.last_error_px:.4f} px (fp32 mean |flow| {self.fp32_mean_flow_px:.3f} px); "
                f"still background |flow| {self.still_fp32_px:.3f} -> {self.still_int8_px:.3f} px; "
                f"step {self.fp32_ms:.2f} -> {self.int8_ms:.2f} ms 1-thread CPU ({self.speed_ratio:.2f}x); "
                f"calibrated on {self.calibration_bins} bins of {self.source} + {STILL_BINS} still-camera bins")


class _Feeds:
    """onnxruntime CalibrationDataReader over recorded step inputs."""

    def __init__(self, feeds: list[dict]):
        self._feeds = iter(feeds)

    def get_next(self):
        return next(self._feeds, None)


def quantize_step_graph(fp32_path, out_path, contract: Contract, height: int, width: int, *,
                        calibration=None, work_dir, nodes=None, percentile: float = PERCENTILE
                        ) -> Int8Report:
    """Write the int8 graph of `fp32_path` to `out_path` and measure it against fp32.

    `nodes`: the convs to quantize (default: `int8_convs`, the measured recipe)."""
    n = contract.bins_per_window
    windows = calibration_windows(n)
    count = (windows + 1) * (n - 1) + 1  # calibration windows, then one to evaluate
    if calibration is None:
        bins, source = synth_bins(contract, count, height, width), "a synth recording"
    else:
        bins, source = recording_bins(calibration, contract, count, height, width), str(calibration)
    still_windows = calibration_windows(n, STILL_BINS)
    still = still_bins(contract, (still_windows + 1) * (n - 1) + 1, height, width)
    split, still_split = windows * (n - 1), still_windows * (n - 1)
    fp32 = Runtime(fp32_path)
    feeds = [f for part in (bins[:split], still[:still_split])
             for f, _ in iter_steps(fp32, part, window_resets(len(part), n))]
    proto = onnx.load(str(fp32_path))
    chosen = list(int8_convs(proto) if nodes is None else nodes)
    convs = sum(nd.op_type == "Conv" for nd in proto.graph.node)
    if not chosen:
        raise EvaedgeError(f"{fp32_path}: int8: no ConvGRU convs to quantize in this graph")
    quantized = Path(work_dir) / "int8.onnx"
    _quantize(fp32_path, quantized, feeds, OP_TYPES, True, nodes=chosen, percentile=percentile)
    int8_contract = dataclasses.replace(contract, precision="int8", extra={
        **contract.extra, "int8_convs": ",".join(chosen),
        "int8_calibration": f"percentile {percentile:g}, {split} bins of {source} + "
                            f"{still_split} still-camera synth bins"})
    proto = onnx.load(str(quantized))
    write_metadata(proto, int8_contract)
    onnx.save(proto, str(out_path))
    report = _evaluate({"fp32": fp32_path, "int8": out_path}, bins[split:], int8_contract, source,
                       split, height, width)
    still_fp32, still_int8 = (still_flow_px(rt, still[still_split:]) for rt in (fp32, Runtime(out_path)))
    return dataclasses.replace(report, still_fp32_px=still_fp32, still_int8_px=still_int8,
                               int8_convs=tuple(chosen), convs=convs)


def still_pixels(bins: np.ndarray, dilation: int = STILL_DILATION_PX) -> np.ndarray:
    """[H,W] bool: pixels with no event within `dilation` px in any of `bins` [K,H,W]."""
    seen = np.any(bins != 0, axis=0)
    h, w = seen.shape
    near = np.zeros_like(seen)
    padded = np.pad(seen, ((0, 0), (dilation, dilation)))
    for dx in range(2 * dilation + 1):  # a square dilation is a row pass then a column pass
        near |= padded[:, dx:dx + w]
    padded, near = np.pad(near, ((dilation, dilation), (0, 0))), np.zeros_like(seen)
    for dy in range(2 * dilation + 1):
        near |= padded[dy:dy + h]
    return ~near


def still_flow_px(runtime: Runtime, window: np.ndarray) -> float:
    """Mean |flow| at the window's last bin over its still pixels (no event nearby)."""
    flows = rollout(runtime, window, window_resets(len(window), runtime.contract.bins_per_window))
    mask = still_pixels(window)
    return float(np.sqrt((flows[-1] ** 2).sum(axis=0))[mask].mean()) if mask.any() else 0.0


def _quantize(fp32_path, out_path, feeds, op_types, per_channel, exclude=(), *, nodes=None,
              percentile: float | None = PERCENTILE, quant_format: QuantFormat = QuantFormat.QDQ) -> None:
    """`percentile` None: MinMax ranges (the recipe before issue 13). `quant_format` QOperator
    writes QLinearConv nodes directly (benchmarks/bench_int8.py compares it with QDQ)."""
    method = CalibrationMethod.MinMax if percentile is None else CalibrationMethod.Percentile
    extra = {} if percentile is None else {"CalibPercentile": float(percentile)}
    # quant_pre_process is skipped on purpose: its symbolic shape inference fails on H/W graphs and
    # gained ~7% on fixed ones; silence the root-logger warning that recommends it (and the
    # histogram calibrator's progress prints).
    with _root_log_level(logging.ERROR), contextlib.redirect_stdout(None):
        quantize_static(
            str(fp32_path), str(out_path), _Feeds(feeds), quant_format=quant_format,
            activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8, per_channel=per_channel,
            op_types_to_quantize=list(op_types) if op_types else None,
            nodes_to_quantize=list(nodes) if nodes else None,
            nodes_to_exclude=list(exclude), calibrate_method=method, extra_options=extra)


@contextlib.contextmanager
def _root_log_level(level: int):
    root = logging.getLogger()
    old = root.level
    root.setLevel(level)
    try:
        yield
    finally:
        root.setLevel(old)


def _evaluate(paths: dict, bins, contract, source, calibration_bins, height, width) -> Int8Report:
    """Flow error int8 vs fp32 over one window, and the step time ratio (1-thread CPU time)."""
    resets = window_resets(len(bins), contract.bins_per_window)
    ref, ours = (rollout(Runtime(paths[p]), bins, resets)[1:] for p in ("fp32", "int8"))
    epe = np.sqrt(((ours - ref) ** 2).sum(axis=1)).mean(axis=(1, 2))  # per bin
    single = {name: Runtime(path, threads=1) for name, path in paths.items()}
    times = step_latency_ms(single, contract, height, width, clock="cpu")
    return Int8Report(contract, source, calibration_bins, len(bins), float(epe.mean()),
                      float(epe[-1]), float(np.sqrt((ref ** 2).sum(axis=1)).mean()),
                      float(np.median(times["fp32"])), float(np.median(times["int8"])))
