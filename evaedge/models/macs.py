"""Parameter and per-step MAC counts (conv multiply-accumulates, bias excluded).

torch.utils.flop_counter counts a convolution as 2 FLOPs per multiply-accumulate and ignores the
bias; we count only convolutions (warp, upsampling, gates and activations are not MACs).
"""

from __future__ import annotations

import torch
from torch.utils.flop_counter import FlopCounterMode

from evaedge.contract import padded_size

_CONV_OPS = ("convolution", "_convolution", "conv2d", "cudnn_convolution", "mkldnn_convolution")


def count_params(model: torch.nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


def count_macs(model, height: int, width: int) -> int:
    """Conv MACs of one step (encoder for one bin + SMR levels + upsampling) at height × width.

    A size that is not a size multiple is counted at the padded size the runtime feeds the model.
    """
    height, width = padded_size(height), padded_size(width)
    bin_ = torch.zeros(1, 1, height, width)
    state = model.initial_state(1, height, width)
    reset = torch.zeros(1)
    with torch.no_grad(), FlopCounterMode(display=False) as counter:
        model.step(bin_, state, reset)
    flops = 0
    for op, count in counter.get_flop_counts()["Global"].items():
        if getattr(op, "__name__", str(op)).split(".")[0] in _CONV_OPS:
            flops += count
    return flops // 2
