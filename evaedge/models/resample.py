"""Bilinear ×r upsampling as a fixed 3×3 conv + PixelShuffle: the same numbers as
F.interpolate(mode="bilinear", align_corners=False), but in onnxruntime a Pad, a Conv and a
DepthToSpace, which ran several times faster than its Resize where benchmarks/edge_design.py
measured both."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


def bilinear_taps(factor: int) -> torch.Tensor:
    """[factor, 3]: output phase a of a coarse pixel i weighs pixels i-1, i, i+1 (half-pixel centres)."""
    taps = torch.zeros(factor, 3, dtype=torch.float64)
    for a in range(factor):
        s = (a + 0.5) / factor - 0.5  # the sample's offset from pixel i, in coarse pixels
        if s < 0:
            taps[a, 0], taps[a, 1] = -s, 1.0 + s
        else:
            taps[a, 1], taps[a, 2] = 1.0 - s, s
    return taps


class ShuffleBilinear(nn.Module):
    """[B,C,h,w] -> [B,C,rh,rw], bilinear (align_corners=False, edges clamped), no learned weights."""

    def __init__(self, factor: int):
        super().__init__()
        self.factor = factor
        taps = bilinear_taps(factor)
        kernel = (taps[:, None, :, None] * taps[None, :, None, :]).reshape(factor * factor, 1, 3, 3)
        self.register_buffer("kernel", kernel.float(), persistent=False)  # not in checkpoints

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, c, h, w = x.shape
        # replicate padding = the clamp at the borders
        padded = F.pad(x.reshape(b * c, 1, h, w), (1, 1, 1, 1), mode="replicate")
        phases = F.conv2d(padded, self.kernel)  # [B*C, r², h, w]
        return F.pixel_shuffle(phases.reshape(b, c * self.factor ** 2, h, w), self.factor)
