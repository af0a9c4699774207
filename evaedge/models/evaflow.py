"""EVA-Flow: shared encoder + stacked SMR levels (paper eq. 3), run one UVG bin per step.

State (named tensors, carried from bin to bin within a window):
  ref32, ref16, ref8  reference features of the window's first bin (bin 0), per level
  h32, h16, h8        ConvGRU hidden state per level
  flow32              F(t0 -> t_j) at 1/32 resolution (in 1/32-pixel units): the next bin's prior
Reset (DESIGN.md contract): the flow is always computed from the incoming state; with reset = 1 the
outgoing state starts a new window at this bin (refs := this bin's features, hidden, flow := 0).
That is arithmetic blending, so one traced graph serves both cases.
"""

from __future__ import annotations

import torch
from torch import nn

from ..errors import EvaedgeError
from .config import LEVELS, ModelConfig
from .layers import BilinearUpsampler, ConvexUpsampler, ConvGRU, Encoder, FlowHead, upsample2
from .warp import Warp

STATE_NAMES = ("ref32", "ref16", "ref8", "h32", "h16", "h8", "flow32")
STATE_STRIDES = {"ref32": 32, "ref16": 16, "ref8": 8, "h32": 32, "h16": 16, "h8": 8, "flow32": 32}


class SMRLevel(nn.Module):
    """One level: warp bin features by the prior flow, ConvGRU, FlowHead residual (eq. 3)."""

    def __init__(self, feat: int, hidden: int, head: int, coarser_hidden: int, warp: str):
        super().__init__()
        self.warp = Warp(warp)
        self.gru = ConvGRU(hidden, 2 * feat + 2 + coarser_hidden)
        self.head = FlowHead(hidden, head)

    def forward(self, feat, ref, flow, h, h_coarser=None):
        """feat, ref [B,C,h,w]; prior flow [B,2,h,w] in this level's pixels -> (flow, hidden)."""
        parts = [self.warp(feat, flow), ref, flow]
        if h_coarser is not None:
            parts.append(h_coarser)
        h = self.gru(h, torch.cat(parts, dim=1))
        return flow + self.head(h), h


class EvaFlow(nn.Module):
    """step(bin [B,1,H,W], state, reset [B]) -> (flow [B,2,H,W], state); forward over a window."""

    def __init__(self, config: ModelConfig):
        super().__init__()
        self.config = config
        self.meta: dict = {}
        c = config.enc_channels
        feats = {32: c[4], 16: c[3], 8: c[2]}
        hidden = dict(zip(LEVELS, config.hidden))
        head = dict(zip(LEVELS, config.head))
        self.encoder = Encoder(config.enc_channels, config.enc_blocks)
        self.levels = nn.ModuleList()
        for i, s in enumerate(LEVELS):
            coarser = hidden[LEVELS[i - 1]] if i else 0
            self.levels.append(SMRLevel(feats[s], hidden[s], head[s], coarser, config.warp))
        if config.upsample == "convex":
            self.upsample = ConvexUpsampler(hidden[8], config.mask_channels)
        else:
            self.upsample = BilinearUpsampler()
        self._channels = {"ref32": feats[32], "ref16": feats[16], "ref8": feats[8],
                          "h32": hidden[32], "h16": hidden[16], "h8": hidden[8], "flow32": 2}

    # --- state -----------------------------------------------------------------------------
    def state_spec(self) -> list[tuple[str, str]]:
        """[(name, "1,C,H/s,W/s")] in state order."""
        return [(n, f"1,{self._channels[n]},H/{STATE_STRIDES[n]},W/{STATE_STRIDES[n]}")
                for n in STATE_NAMES]

    def initial_state(self, batch: int, height: int, width: int, device=None,
                      dtype=torch.float32) -> list[torch.Tensor]:
        """Zero state for a batch at input size height × width."""
        _check_size(height, width)
        device = device or next(self.parameters()).device
        return [torch.zeros(batch, self._channels[n], height // STATE_STRIDES[n],
                            width // STATE_STRIDES[n], device=device, dtype=dtype)
                for n in STATE_NAMES]

    # --- the per-bin step ------------------------------------------------------------------
    def step(self, bin: torch.Tensor, state: list[torch.Tensor], reset: torch.Tensor):
        """One UVG bin [B,1,H,W] -> flow F(t0 -> t_j) [B,2,H,W] (pixels) and the outgoing state."""
        if not (torch.jit.is_tracing() or torch.onnx.is_in_onnx_export()):
            _check_size(bin.shape[-2], bin.shape[-1])
        feats = self.encoder(bin)
        refs, hiddens, flow32 = state[0:3], state[3:6], state[6]
        flow, new_hiddens, new_flow32 = self._smr(feats, refs, hiddens, flow32)
        r = reset.reshape(-1, 1, 1, 1).to(bin.dtype)
        keep = 1.0 - r
        out = [r * f + keep * ref for f, ref in zip(feats, refs)]
        out += [keep * h for h in new_hiddens]
        out.append(keep * new_flow32)
        return flow, out

    def _smr(self, feats, refs, hiddens, flow32):
        """Coarse-to-fine SMR over the pyramid -> (full-res flow, hiddens, flow at 1/32)."""
        flow, h_coarser, new_hiddens, flow_coarsest = flow32, None, [], None
        for i, level in enumerate(self.levels):
            if i:
                flow = 2.0 * upsample2(flow)
                h_coarser = upsample2(h_coarser)
            flow, h = level(feats[i], refs[i], flow, hiddens[i], h_coarser)
            h_coarser = h
            new_hiddens.append(h)
            if i == 0:
                flow_coarsest = flow
        return self.upsample(flow, h_coarser), new_hiddens, flow_coarsest

    # --- a whole window (training) -----------------------------------------------------------
    def forward(self, bins: torch.Tensor) -> torch.Tensor:
        """bins [B,N,H,W] -> flows [B,N,2,H,W], flows[:,0] = 0; the encoder runs on all bins at once.

        Same numbers as step() with reset=1 on bin 0 (from any state) and 0 after it.
        """
        b, n, height, width = bins.shape
        _check_size(height, width)
        pyramid = [f.reshape(b, n, *f.shape[1:]) for f in self.encoder(bins.reshape(b * n, 1, height, width))]
        refs = [f[:, 0] for f in pyramid]
        state = self.initial_state(b, height, width, bins.device, bins.dtype)
        hiddens, flow32 = state[3:6], state[6]
        flows = [bins.new_zeros(b, 2, height, width)]
        for j in range(1, n):
            flow, hiddens, flow32 = self._smr([f[:, j] for f in pyramid], refs, hiddens, flow32)
            flows.append(flow)
        return torch.stack(flows, dim=1)


def _check_size(height: int, width: int) -> None:
    if height % 32 or width % 32 or height <= 0 or width <= 0:
        raise EvaedgeError(f"input size {height}x{width}: height and width must be positive "
                           "multiples of 32")
