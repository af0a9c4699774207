"""Building blocks: encoder (feature pyramid), ConvGRU, FlowHead, ×8 flow upsampling."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from evaedge.models.resample import ShuffleBilinear


SEPARABLE_CHANNEL_BLOCK = 16  # onnxruntime's NCHWc block on AVX-512 (8 on AVX2)


def conv3x3(cin: int, cout: int, stride: int = 1, separable: bool = False) -> nn.Module:
    """A 3×3 conv; separable: depthwise 3×3 then pointwise 1×1 (about 9× fewer MACs)."""
    if separable:
        return SeparableConv(cin, cout, stride)
    return nn.Conv2d(cin, cout, 3, stride=stride, padding=1)


class SeparableConv(nn.Sequential):
    """Depthwise 3×3 (no bias, no activation between: Xception's form) + pointwise 1×1."""

    def __init__(self, cin: int, cout: int, stride: int = 1):
        super().__init__(nn.Conv2d(cin, cin, 3, stride=stride, padding=1, groups=cin, bias=False),
                         nn.Conv2d(cin, cout, 1))


def act(x: torch.Tensor) -> torch.Tensor:
    """Leaky ReLU: with sparse event input and no normalisation, plain ReLU units die early in
    training (measured: the whole 1/8–1/32 encoder output went to zero) and never recover."""
    return F.leaky_relu(x, 0.1)


class Act(nn.Module):
    def forward(self, x):
        return act(x)


class ResBlock(nn.Module):
    """x + conv(act(conv(x))), then act. No normalisation: batch/time independent, folds in ONNX."""

    def __init__(self, channels: int):
        super().__init__()
        self.conv1 = conv3x3(channels, channels)
        self.conv2 = conv3x3(channels, channels)

    def forward(self, x):
        return act(x + self.conv2(act(self.conv1(x))))


class Encoder(nn.Module):
    """One UVG bin [B,1,H,W] -> features at strides 2, 4, 8, 16, 32 ([B,C_k,H/s,W/s])."""

    def __init__(self, channels, blocks):
        super().__init__()
        stages, cin = [], 1
        for cout, nblocks in zip(channels, blocks):
            layers = [conv3x3(cin, cout, stride=2), Act()]
            layers += [ResBlock(cout) for _ in range(nblocks)]
            stages.append(nn.Sequential(*layers))
            cin = cout
        self.stages = nn.ModuleList(stages)

    def forward(self, x):
        feats = []
        for stage in self.stages:
            x = stage(x)
            feats.append(x)
        return feats


class ConvGRU(nn.Module):
    """h' = (1−z)·h + z·tanh(Conv([r·h, x])), z, r = σ(Conv([h, x])) (one fused conv for z and r)."""

    def __init__(self, hidden: int, inputs: int, separable: bool = False):
        super().__init__()
        self.hidden = hidden
        # separable: zero channels pad [h, x] to a multiple of 16, where onnxruntime's blocked
        # (NCHWc) depthwise kernel applies; on 131 channels its generic grouped conv was ~7x slower
        self.pad = -(hidden + inputs) % SEPARABLE_CHANNEL_BLOCK if separable else 0
        self.convzr = conv3x3(hidden + inputs + self.pad, 2 * hidden, separable=separable)
        self.convq = conv3x3(hidden + inputs + self.pad, hidden, separable=separable)

    def forward(self, h, x):
        """x: the input [B,inputs,h,w], or its parts in channel order (a list): then the zero
        channels pad only the last part, once for both convs (the same tensors as padding [h, x]
        twice; the whole-width Pads were ~5% of the edge step)."""
        parts = list(x) if isinstance(x, (list, tuple)) else [x]
        if self.pad:
            parts[-1] = F.pad(parts[-1], (0, 0, 0, 0, 0, self.pad))
        zr = torch.sigmoid(self.convzr(torch.cat([h] + parts, dim=1)))
        z, r = zr[:, :self.hidden], zr[:, self.hidden:]
        q = torch.tanh(self.convq(torch.cat([r * h] + parts, dim=1)))
        return h + z * (q - h)


class FlowHead(nn.Module):
    """Hidden state -> residual flow [B,2,h,w] (two convs, as the paper)."""

    def __init__(self, hidden: int, mid: int, separable: bool = False):
        super().__init__()
        self.conv1 = conv3x3(hidden, mid, separable=separable)
        self.conv2 = conv3x3(mid, 2)

    def forward(self, h):
        return self.conv2(act(self.conv1(h)))


def local_correlation(ref: torch.Tensor, feat: torch.Tensor, radius: int) -> torch.Tensor:
    """[B,C,h,w] ×2 -> [B,(2r+1)²,h,w]: mean over channels of ref(x)·feat(x+d), |d| <= r, zeros
    outside.

    A cheap explicit motion cue in few plain ONNX ops: the (2r+1)² shifted copies of feat (slices
    of the padded map, one Concat), one product with ref, one mean. onnxruntime's per-node cost is
    much of a small model's step: a product and a mean per shift were ~27 nodes a level, and a
    one-hot depthwise conv for the shifts measured slower than the slices."""
    b, c, h, w = feat.shape
    size = 2 * radius + 1
    padded = F.pad(feat, (radius, radius, radius, radius))
    shifted = torch.cat([padded[:, :, dy:dy + h, dx:dx + w] for dy in range(size) for dx in range(size)],
                        dim=1).reshape(b, size * size, c, h, w)
    return (shifted * ref.unsqueeze(1)).mean(dim=2)


def upsample2(x: torch.Tensor) -> torch.Tensor:
    """Bilinear ×2 (F.interpolate's numbers, align_corners=False) as two interpolation matmuls."""
    return bilinear_upsample(x, 2)


def bilinear_upsample(x: torch.Tensor, factor: int) -> torch.Tensor:
    """Bilinear ×factor of [B,C,h,w] as rows-then-columns matmuls with bilinear_matrix: the same
    numbers as F.interpolate (to float rounding), and faster in onnxruntime than its Resize (the
    full-resolution Resize was the edge step's costliest node: 1.5 of ~14 ms)."""
    rows = bilinear_matrix(x.shape[-2], factor, x)
    cols = bilinear_matrix(x.shape[-1], factor, x)
    return torch.matmul(torch.matmul(rows, x), cols.transpose(0, 1))


class ConvexUpsampler(nn.Module):
    """Flow at 1/f [B,2,h,w] -> full resolution [B,2,fh,fw] by a learned convex combination of
    each coarse pixel's 3×3 neighbourhood (RAFT). The neighbourhood is nine padded slices and the
    result a PixelShuffle (DepthToSpace), all plain ONNX ops (no Im2Col)."""

    def __init__(self, hidden: int, mid: int, factor: int = 8):
        super().__init__()
        self.factor = factor
        self.conv1 = conv3x3(hidden, mid)
        self.conv2 = nn.Conv2d(mid, 9 * self.factor ** 2, 1)

    def forward(self, flow, h):
        b, _, hh, ww = flow.shape
        r2 = self.factor ** 2
        # 0.25 scales the mask logits as RAFT does, which keeps early training stable
        mask = 0.25 * self.conv2(act(self.conv1(h)))
        mask = mask.view(b, 9, r2, hh, ww)
        if torch.onnx.is_in_onnx_export():  # onnxruntime's Softmax off the last axis is ~8x slower
            mask = torch.exp(mask - mask.amax(dim=1, keepdim=True))
            mask = mask / mask.sum(dim=1, keepdim=True)
        else:
            mask = torch.softmax(mask, dim=1)
        padded = F.pad(flow * self.factor, (1, 1, 1, 1), mode="replicate")
        up = 0
        for k in range(9):
            dy, dx = divmod(k, 3)
            shifted = padded[:, :, dy:dy + hh, dx:dx + ww]  # [B,2,h,w]
            up = up + mask[:, k].unsqueeze(1) * shifted.unsqueeze(2)  # [B,2,r2,h,w]
        return F.pixel_shuffle(up.reshape(b, 2 * r2, hh, ww), self.factor)


class BilinearUpsampler(nn.Module):
    """Flow at 1/f -> full resolution, bilinear ×f (values scaled by f)."""

    def __init__(self, factor: int = 8, resample: str = "resize"):
        super().__init__()
        self.factor = factor
        self.shuffle = ShuffleBilinear(factor) if resample == "shuffle" else None

    def forward(self, flow, h):
        if self.shuffle is not None:
            return self.factor * self.shuffle(flow)
        return self.factor * bilinear_upsample(flow, self.factor)


def bilinear_matrix(size: int, factor: int, like: torch.Tensor) -> torch.Tensor:
    """[size·factor, size]: row i holds the weights of F.interpolate(scale_factor=factor,
    mode="bilinear", align_corners=False) along one axis (source (i + ½)/factor − ½, clamped)."""
    out = torch.arange(size * factor, dtype=like.dtype, device=like.device)
    src = ((out + 0.5) * (1.0 / factor) - 0.5).clamp(min=0.0)
    x0 = torch.floor(src)
    frac = (src - x0).unsqueeze(1)
    x1 = (x0 + 1.0).clamp(max=size - 1)
    cols = torch.arange(size, dtype=like.dtype, device=like.device).unsqueeze(0)
    return (1.0 - frac) * (cols == x0.unsqueeze(1)).to(like.dtype) + frac * (cols == x1.unsqueeze(1)).to(like.dtype)
