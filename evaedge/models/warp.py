"""Backward feature warp: out(x) = f(x + flow(x)), bilinear, zero outside the image.

Two forms with the same numbers: `grid_sample` (one ONNX GridSample node, slow in onnxruntime on
CPU) and `gather` (floor indices + four GatherElements + weights: plain fast ONNX ops). Pixel
centres sit at integer coordinates (align_corners=True), so both agree to float rounding.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


def _pixel_grid(flow: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Sample positions x + u, y + v for flow [B,2,H,W] -> two [B,H,W] tensors."""
    _, _, h, w = flow.shape
    ys = torch.arange(h, dtype=flow.dtype, device=flow.device).view(1, h, 1)
    xs = torch.arange(w, dtype=flow.dtype, device=flow.device).view(1, 1, w)
    return xs + flow[:, 0], ys + flow[:, 1]


def warp_grid_sample(feat: torch.Tensor, flow: torch.Tensor) -> torch.Tensor:
    """[B,C,H,W], [B,2,H,W] -> [B,C,H,W] with F.grid_sample (zeros padding)."""
    _, _, h, w = feat.shape
    px, py = _pixel_grid(flow)
    # align_corners=True maps -1..1 onto pixel centres 0..W-1 (max(…,1) guards a 1-pixel axis)
    gx = px * (2.0 / max(w - 1, 1)) - 1.0
    gy = py * (2.0 / max(h - 1, 1)) - 1.0
    grid = torch.stack((gx, gy), dim=-1)
    return F.grid_sample(feat, grid, mode="bilinear", padding_mode="zeros", align_corners=True)


def warp_gather(feat: torch.Tensor, flow: torch.Tensor) -> torch.Tensor:
    """[B,C,H,W], [B,2,H,W] -> [B,C,H,W] by gathering the four bilinear corners."""
    b, c, h, w = feat.shape
    px, py = _pixel_grid(flow)
    x0 = torch.floor(px)
    y0 = torch.floor(py)
    wx1 = px - x0
    wy1 = py - y0
    flat = feat.reshape(b, c, h * w)
    out = torch.zeros_like(flat)
    for dx, dy in ((0, 0), (1, 0), (0, 1), (1, 1)):
        cx = x0 + dx
        cy = y0 + dy
        weight = (wx1 if dx else 1.0 - wx1) * (wy1 if dy else 1.0 - wy1)
        inside = (cx >= 0) & (cx <= w - 1) & (cy >= 0) & (cy <= h - 1)
        weight = weight * inside.to(feat.dtype)  # zeros padding: outside corners contribute 0
        idx = (cy.clamp(0, h - 1) * w + cx.clamp(0, w - 1)).to(torch.int64)
        idx = idx.reshape(b, 1, h * w).expand(b, c, h * w)
        out = out + torch.gather(flat, 2, idx) * weight.reshape(b, 1, h * w)
    return out.reshape(b, c, h, w)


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
