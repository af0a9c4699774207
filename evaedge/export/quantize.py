"""int8: onnxruntime static QDQ quantization, calibrated on real UVG bins through the step loop.

Activations QUInt8 and weights QInt8 (per channel): the only combination whose convs onnxruntime
fuses on x86 (signed activations made the model slower here). Calibration feeds are the inputs the
fp32 graph sees in a real rollout (evolving states), not zero states.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import onnx

from ..contract import Contract
from .calibration import recording_bins, synth_bins
from .metadata import write_metadata
from ..runtime import Runtime
from .parity import iter_steps, rollout, window_resets
from .timing import step_latency_ms

# Measured (benchmarks/bench_export.py, small preset): quantizing every op was 4-5x less accurate
# and slower than the convs alone; adding the ReLUs changed nothing.
OP_TYPES = ("Conv",)
CALIBRATION_BINS = 60  # measured: MinMax ranges from 1 window were 3-4x worse than from 60 bins


def calibration_windows(bins_per_window: int) -> int:
    return max(2, -(-CALIBRATION_BINS // (bins_per_window - 1)))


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

    @property
    def speed_ratio(self) -> float:
        return self.fp32_ms / self.int8_ms

    def line(self) -> str:
        return (f"int8 vs fp32 over a {self.eval_bins}-bin window: EPE mean {self.mean_error_px:.4f} px, "
                f"last bin {self.last_error_px:.4f} px (fp32 mean |flow| {self.fp32_mean_flow_px:.3f} px); "
                f"step {self.fp32_ms:.2f} -> {self.int8_ms:.2f} ms 1-thread CPU ({self.speed_ratio:.2f}x); "
                f"calibrated on {self.calibration_bins} bins of {self.source}")


class _Feeds:
    """onnxruntime CalibrationDataReader over recorded step inputs."""

    def __init__(self, feeds: list[dict]):
        self._feeds = iter(feeds)

    def get_next(self):
        return next(self._feeds, None)


def quantize_step_graph(fp32_path, out_path, contract: Contract, height: int, width: int, *,
                        calibration=None, work_dir, op_types=OP_TYPES, per_channel: bool = True
                        ) -> Int8Report:
    """Write the int8 graph of `fp32_path` to `out_path` and measure it against fp32."""
    n = contract.bins_per_window
    windows = calibration_windows(n)
    count = (windows + 1) * (n - 1) + 1  # calibration windows, then one to evaluate
    if calibration is None:
        bins, source = synth_bins(contract, count, height, width), "a synth recording"
    else:
        bins, source = recording_bins(calibration, contract, count, height, width), str(calibration)
    split = windows * (n - 1)
    fp32 = Runtime(fp32_path)
    feeds = [f for f, _ in iter_steps(fp32, bins[:split], window_resets(split, n))]
    quantized = Path(work_dir) / "int8.onnx"
    _quantize(fp32_path, quantized, feeds, op_types, per_channel)
    int8_contract = dataclasses.replace(contract, precision="int8")
    proto = onnx.load(str(quantized))
    write_metadata(proto, int8_contract)
    onnx.save(proto, str(out_path))
    return _evaluate({"fp32": fp32_path, "int8": out_path}, bins[split:], int8_contract, source,
                     split, height, width)


def _quantize(fp32_path, out_path, feeds, op_types, per_channel, exclude=()) -> None:
    from onnxruntime.quantization import CalibrationMethod, QuantFormat, QuantType, quantize_static

    # quant_pre_process is skipped on purpose: its symbolic shape inference fails on H/W graphs and
    # gained ~7% on fixed ones; silence the root-logger warning that recommends it.
    with _root_log_level(logging.ERROR):
        quantize_static(
            str(fp32_path), str(out_path), _Feeds(feeds), quant_format=QuantFormat.QDQ,
            activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8, per_channel=per_channel,
            op_types_to_quantize=list(op_types) if op_types else None,
            nodes_to_exclude=list(exclude), calibrate_method=CalibrationMethod.MinMax)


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
