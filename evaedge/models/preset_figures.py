"""Every preset's shape, parameters and conv MACs per step, measured with torch: the table that
`evaedge models` prints without torch (evaedge/onnx/presets.py reads it from the asset)."""

from __future__ import annotations

import torch

from evaedge.models.config import PRESETS, get_preset
from evaedge.models.evaflow import EvaFlow
from evaedge.models.macs import count_macs, count_params
from evaedge.onnx.presets import MEASURE_COMMAND


def measure_table() -> dict:
    """Build every preset and count its parameters and MACs per step."""
    return {"measured_by": MEASURE_COMMAND, "torch": torch.__version__.split("+")[0],
            "presets": [measure_preset(name) for name in PRESETS]}


def measure_preset(name: str) -> dict:
    """One preset's row: its shape and timing settings, parameters and conv MACs per step."""
    cfg = get_preset(name)
    model = EvaFlow(cfg)
    return {"preset": name, "params": count_params(model), "height": cfg.height, "width": cfg.width,
            "macs_per_step": count_macs(model, cfg.height, cfg.width), "bins": cfg.bins,
            "tau_us": cfg.tau_us, "upsample": cfg.upsample, "warp": cfg.warp}
