"""EVA-Flow: shared encoder + stacked SMR levels (paper eq. 3), run one UVG bin per step.

State (named tensors, carried from bin to bin within a window), for levels (32, 16, 8):
  ref32, ref16, ref8  reference features of the window's first bin (bin 0), per level
  h32, h16, h8        ConvGRU hidden state per level
  flow32              F(t0 -> t_j) at the coarsest level (in its pixel units): the next bin's prior
(a config with levels (32, 16, 8, 4) adds ref4 and h4; one with fine_corr = 4 adds ref4 last: bin 0's
stride-4 features, for the fine correlation cue). Reset (the step contract, docs/design.md): the flow
is always computed from the incoming state; with reset = 1 the outgoing state starts a new window at
this bin (refs := this bin's features, hidden, flow := 0). That is arithmetic blending, so one
traced graph serves both cases.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from evaedge.contract import DEFAULT_SIZE_MULTIPLE
from evaedge.errors import EvaedgeError
from evaedge.models.config import LEVELS, STRIDES, ModelConfig
from evaedge.models.layers import (BilinearUpsampler, ConvexUpsampler, ConvGRU, Encoder, FlowHead,
                     local_correlation, upsample2)
from evaedge.models.resample import ShuffleBilinear
from evaedge.models.warp import Warp


FINE_RADIUS = 1  # the fine correlation's shifts: 3×3 at stride 4, ±4 px


def space_to_depth_weight(channels: int, factor: int) -> torch.Tensor:
    """One-hot conv weight [C·f², C, f, f] for which conv2d(x, w, stride=f) == pixel_unshuffle(x, f)."""
    n = channels * factor * factor  # output (c·f + i)·f + j takes input c at (i, j): the flat index
    return torch.eye(n).reshape(n, channels, factor, factor)


def state_names(levels=LEVELS, fine: int = 0) -> tuple[str, ...]:
    """("ref32", "ref16", "ref8", "h32", "h16", "h8", "flow32") for the paper's levels (+ "ref4"
    last with a fine correlation at stride 4)."""
    return (tuple(f"ref{s}" for s in levels) + tuple(f"h{s}" for s in levels)
            + (f"flow{levels[0]}",) + ((f"ref{fine}",) if fine else ()))


STATE_NAMES = state_names()


class SMRLevel(nn.Module):
    """One level: warp bin features by the prior flow, ConvGRU, FlowHead residual (eq. 3)."""

    def __init__(self, feat: int, hidden: int, head: int, coarser_hidden: int, warp: str,
                 corr_radius: int = 0, separable: bool = False, extra: int = 0):
        super().__init__()
        self.warp = Warp(warp)
        self.corr_radius = corr_radius
        corr = (2 * corr_radius + 1) ** 2 if corr_radius else 0
        self.gru = ConvGRU(hidden, 2 * feat + 2 + coarser_hidden + corr + extra, separable)
        self.head = FlowHead(hidden, head, separable)

    def forward(self, feat, ref, flow, h, h_coarser=None, extra=None):
        """feat, ref [B,C,h,w]; prior flow [B,2,h,w] in this level's pixels -> (flow, hidden);
        extra: more GRU input (the fine correlation cue) or None."""
        warped = self.warp(feat, flow)
        parts = [warped, ref, flow]
        if self.corr_radius:
            parts.append(local_correlation(ref, warped, self.corr_radius))
        if h_coarser is not None:
            parts.append(h_coarser)
        if extra is not None:
            parts.append(extra)
        h = self.gru(h, parts)
        return flow + self.head(h), h


class EvaFlow(nn.Module):
    """step(bin [B,1,H,W], state, reset [B]) -> (flow [B,2,H,W], state); forward over a window."""

    def __init__(self, config: ModelConfig):
        super().__init__()
        self.config = config
        self.meta: dict = {}
        levels = config.levels
        feats = [config.enc_channels[STRIDES.index(s)] for s in levels]
        self.encoder = Encoder(config.enc_channels, config.enc_blocks)
        fine = config.fine_corr
        fine_channels = (2 * FINE_RADIUS + 1) ** 2 * (levels[-1] // fine) ** 2 if fine else 0
        self.levels = nn.ModuleList(
            SMRLevel(feats[i], config.hidden[i], config.head[i], config.hidden[i - 1] if i else 0,
                     config.warp, config.corr_radius, config.separable,
                     fine_channels if i == len(levels) - 1 else 0) for i in range(len(levels)))
        finest = levels[-1]
        if config.upsample == "convex":
            self.upsample = ConvexUpsampler(config.hidden[-1], config.mask_channels, finest)
        else:
            self.upsample = BilinearUpsampler(finest, config.resample)
        # bilinear ×2 between levels: interpolation matmuls, or the same numbers as a conv + DepthToSpace
        self.upsample2 = ShuffleBilinear(2) if config.resample == "shuffle" else upsample2
        if fine:  # the stride-4 features projected to fine_channels: a cheap cue, a small state
            self.fine_proj = nn.Conv2d(config.enc_channels[STRIDES.index(fine)], config.fine_channels, 1)
            self.register_buffer("fine_s2d", space_to_depth_weight((2 * FINE_RADIUS + 1) ** 2,
                                                                   levels[-1] // fine), persistent=False)
        self.state_names = state_names(levels, fine)
        self._init_weights()
        self._shape = {**{f"ref{s}": (c, s) for s, c in zip(levels, feats)},
                       **{f"h{s}": (c, s) for s, c in zip(levels, config.hidden)},
                       f"flow{levels[0]}": (2, levels[0]),
                       **({f"ref{fine}": (config.fine_channels, fine)} if fine else {})}

    def _init_weights(self):
        """He init (keeps feature scale through the bias-only, norm-free encoder), zero bias; the
        FlowHeads' last conv starts at zero so training starts from zero flow instead of from
        large random flows whose first gradients silence the encoder."""
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, a=0.1, mode="fan_in", nonlinearity="leaky_relu")
                if m.bias is not None:
                    nn.init.zeros_(m.bias)
        for level in self.levels:
            nn.init.zeros_(level.head.conv2.weight)

    # --- state -----------------------------------------------------------------------------
    def state_spec(self) -> list[tuple[str, str]]:
        """[(name, "1,C,H/s,W/s")] in state order."""
        return [(n, f"1,{self._shape[n][0]},H/{self._shape[n][1]},W/{self._shape[n][1]}")
                for n in self.state_names]

    def initial_state(self, batch: int, height: int, width: int, device=None,
                      dtype=torch.float32) -> list[torch.Tensor]:
        """Zero state for a batch at input size height × width."""
        _check_size(height, width)
        device = device or next(self.parameters()).device
        return [torch.zeros(batch, c, height // s, width // s, device=device, dtype=dtype)
                for c, s in (self._shape[n] for n in self.state_names)]

    # --- the per-bin step ------------------------------------------------------------------
    def step(self, bin: torch.Tensor, state: list[torch.Tensor], reset: torch.Tensor):
        """One UVG bin [B,1,H,W] -> flow F(t0 -> t_j) [B,2,H,W] (pixels) and the outgoing state."""
        if not (torch.jit.is_tracing() or torch.onnx.is_in_onnx_export()):
            _check_size(bin.shape[-2], bin.shape[-1])
        stage_feats = self.encoder(bin)
        feats = self._pyramid(stage_feats)
        n = len(feats)
        refs, hiddens, coarse_flow = state[:n], state[n:2 * n], state[2 * n]
        fine_feat = self._fine_feat(stage_feats)
        cue = self._fine_cue(state[2 * n + 1], fine_feat) if fine_feat is not None else None
        flow, new_hiddens, new_coarse_flow = self._smr(feats, refs, hiddens, coarse_flow, cue)
        r = reset.reshape(-1, 1, 1, 1).to(bin.dtype)
        keep = 1.0 - r
        out = [r * f + keep * ref for f, ref in zip(feats, refs)]
        out += [keep * h for h in new_hiddens]
        out.append(keep * new_coarse_flow)
        if fine_feat is not None:
            out.append(r * fine_feat + keep * state[2 * n + 1])
        return flow, out

    def _fine_feat(self, stage_feats):
        """The encoder's stride-`fine_corr` features projected to fine_channels, or None without
        a fine correlation."""
        fine = self.config.fine_corr
        return self.fine_proj(stage_feats[STRIDES.index(fine)]) if fine else None

    def _fine_cue(self, ref, feat):
        """Correlation of bin 0's and this bin's stride-4 features (3×3 shifts, not warped: it
        reads the residual sub-cell motion the stride-8 level cannot see), space-to-depth to the
        finest level: [B, 9·(8/4)², H/8, W/8]. The space-to-depth is a one-hot strided conv
        (exact: one tap of weight 1): onnxruntime's 6-D Transpose for pixel_unshuffle was slower."""
        factor = self.config.levels[-1] // self.config.fine_corr
        return F.conv2d(local_correlation(ref, feat, FINE_RADIUS), self.fine_s2d, stride=factor)

    def _pyramid(self, stage_feats):
        """Encoder stage outputs -> the SMR levels' features, coarse first."""
        return [stage_feats[STRIDES.index(s)] for s in self.config.levels]

    def _smr(self, feats, refs, hiddens, coarse_flow, fine_cue=None):
        """Coarse-to-fine SMR -> (full-res flow, hiddens, flow at the coarsest level); fine_cue
        joins the finest level's GRU input."""
        flow, h_coarser, new_hiddens, flow_coarsest = coarse_flow, None, [], None
        last = len(self.levels) - 1
        for i, level in enumerate(self.levels):
            if i:
                flow = 2.0 * self.upsample2(flow)
                h_coarser = self.upsample2(h_coarser)
            flow, h = level(feats[i], refs[i], flow, hiddens[i], h_coarser,
                            fine_cue if i == last else None)
            h_coarser = h
            new_hiddens.append(h)
            if i == 0:
                flow_coarsest = flow
        return self.upsample(flow, h_coarser), new_hiddens, flow_coarsest

    # --- a whole window (training) -----------------------------------------------------------
    def forward(self, bins: torch.Tensor) -> torch.Tensor:
        """bins [B,N,H,W] -> flows [B,N,2,H,W], flows[:,0] = 0; one encoder call for all bins.

        Same numbers as step() with reset=1 on bin 0 (from any state) and 0 after it.
        """
        b, n, height, width = bins.shape
        _check_size(height, width)
        stage_feats = self.encoder(bins.reshape(b * n, 1, height, width))
        pyramid = [f.reshape(b, n, *f.shape[1:]) for f in self._pyramid(stage_feats)]
        refs = [f[:, 0] for f in pyramid]
        fine = self._fine_feat(stage_feats)
        fine = fine.reshape(b, n, *fine.shape[1:]) if fine is not None else None
        state = self.initial_state(b, height, width, bins.device, bins.dtype)
        k = len(pyramid)
        hiddens, coarse_flow = state[k:2 * k], state[2 * k]
        flows = [bins.new_zeros(b, 2, height, width)]
        for j in range(1, n):
            cue = self._fine_cue(fine[:, 0], fine[:, j]) if fine is not None else None
            flow, hiddens, coarse_flow = self._smr([f[:, j] for f in pyramid], refs, hiddens,
                                                   coarse_flow, cue)
            flows.append(flow)
        return torch.stack(flows, dim=1)


def _check_size(height: int, width: int) -> None:
    m = DEFAULT_SIZE_MULTIPLE
    if height % m or width % m or height <= 0 or width <= 0:
        raise EvaedgeError(f"input size {height}x{width}: height and width must be positive "
                           f"multiples of {m}")
