"""Backward feature warp: out(x) = f(x + flow(x)), bilinear, zero outside the image.

Two forms with the same numbers: `grid_sample` (one ONNX GridSample node, slow in onnxruntime on
CPU) and `gather` (floor indices, one GatherElements for the four corners, weights: plain fast ONNX ops). Pixel
centres sit at integer coordinates (align_corners=True), so both agree to float rounding.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


def _pixel_grid(flow: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Sample positions x + u, y + v for flow [B,2,H,W] -> two [B,1,H,W] tensors."""
    _, _, h, w = flow.shape
    ys = torch.arange(h, dtype=flow.dtype, device=flow.device).view(1, 1, h, 1)
    xs = torch.arange(w, dtype=flow.dtype, device=flow.device).view(1, 1, 1, w)
    return xs + flow[:, 0:1], ys + flow[:, 1:2]


def warp_grid_sample(feat: torch.Tensor, flow: torch.Tensor) -> torch.Tensor:
    """[B,C,H,W], [B,2,H,W] -> [B,C,H,W] with F.grid_sample (zeros padding)."""
    _, _, h, w = feat.shape
    px, py = _pixel_grid(flow)
    # align_corners=True maps -1..1 onto pixel centres 0..W-1 (max(…,1) guards a 1-pixel axis)
    gx = px * (2.0 / max(w - 1, 1)) - 1.0
    gy = py * (2.0 / max(h - 1, 1)) - 1.0
    grid = torch.cat((gx, gy), dim=1).permute(0, 2, 3, 1)  # [B,H,W,2]
    return F.grid_sample(feat, grid, mode="bilinear", padding_mode="zeros", align_corners=True)


_CORNER_DX = (0.0, 1.0, 0.0, 1.0)  # the four bilinear corners (x0 + dx, y0 + dy)
_CORNER_DY = (0.0, 0.0, 1.0, 1.0)


def warp_gather(feat: torch.Tensor, flow: torch.Tensor) -> torch.Tensor:
    """[B,C,H,W], [B,2,H,W] -> [B,C,H,W] by gathering the four bilinear corners.

    All four corners in one GatherElements over [B,C,4·H·W] (then weights, a sum over the corners):
    ~15 ONNX nodes instead of ~40 for a loop over the corners, and at this model size onnxruntime's
    per-node cost, not arithmetic, is most of a step (docs/edge.md)."""
    out_dtype = feat.dtype
    if feat.dtype != torch.float32 or flow.dtype != torch.float32:
        # under bf16/fp16 autocast: pixel coordinates and flat indices need float32 (bf16's 8-bit
        # mantissa cannot even count past 256 pixels)
        feat, flow = feat.float(), flow.float()
    b, c, h, w = feat.shape
    px, py = _pixel_grid(flow)
    x0, y0 = torch.floor(px), torch.floor(py)
    dx = torch.tensor(_CORNER_DX, dtype=feat.dtype, device=feat.device).view(1, 4, 1, 1)
    dy = torch.tensor(_CORNER_DY, dtype=feat.dtype, device=feat.device).view(1, 4, 1, 1)
    cx, cy = x0 + dx, y0 + dy  # [B,4,H,W]
    # (1 - d) + (2d - 1)·w is exactly 1 - w for d = 0 and w for d = 1
    wx = (1.0 - dx) + (2.0 * dx - 1.0) * (px - x0)
    wy = (1.0 - dy) + (2.0 * dy - 1.0) * (py - y0)
    cxc, cyc = cx.clamp(0, w - 1), cy.clamp(0, h - 1)
    inside = (cxc == cx) & (cyc == cy)  # a corner that clamping moves lies outside the image
    weight = wx * wy * inside.to(feat.dtype)  # zeros padding: outside corners contribute 0
    idx = (cyc * w + cxc).to(torch.int64)
    idx = idx.reshape(b, 1, 4 * h * w).expand(b, c, 4 * h * w)
    corners = torch.gather(feat.reshape(b, c, h * w), 2, idx).reshape(b, c, 4, h * w)
    out = (corners * weight.reshape(b, 1, 4, h * w)).sum(dim=2).reshape(b, c, h, w)
    return out if out.dtype == out_dtype else out.to(out_dtype)


class Warp(nn.Module):
    """The feature warp as its own module, so its ONNX nodes stay identifiable in profiles."""

    def __init__(self, mode: str = "gather"):
        super().__init__()
        if mode not in ("gather", "grid_sample"):
            raise ValueError(f"warp mode must be gather or grid_sample, not {mode!r}")
        self.mode = mode

    def forward(self, feat: torch.Tensor, flow: torch.Tensor) -> torch.Tensor:
        if self.mode == "gather":
            return warp_gather(feat, flow)
        return warp_grid_sample(feat, flow)
