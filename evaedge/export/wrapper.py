"""The per-bin step as an nn.Module with the contract's flat, named I/O (torch)."""

from __future__ import annotations

import torch
from torch import nn

from evaedge.contract import INPUT_BIN, INPUT_RESET, OUTPUT_FLOW, state_input_name, state_output_name


class StepGraph(nn.Module):
    """`model.step` as (bin [1,1,H,W], reset [1], *<s>_in) -> (flow [1,2,H,W], *<s>_out)."""

    def __init__(self, model: nn.Module):
        super().__init__()
        self.model = model
        self.state_spec = list(model.state_spec())
        self.state_names = [name for name, _ in self.state_spec]

    def forward(self, bin, reset, *state):
        flow, new_state = self.model.step(bin, list(state), reset)
        return (flow, *new_state)

    def input_names(self) -> list[str]:
        return [INPUT_BIN, INPUT_RESET] + [state_input_name(s) for s in self.state_names]

    def output_names(self) -> list[str]:
        return [OUTPUT_FLOW] + [state_output_name(s) for s in self.state_names]

    def example_inputs(self, height: int, width: int, seed: int = 0) -> tuple:
        """Random (not zero) inputs, so nothing value-dependent hides in the trace."""
        gen = torch.Generator().manual_seed(seed)
        bin_ = torch.randn(1, 1, height, width, generator=gen)
        state = [torch.randn(s.shape, generator=gen) * 0.1
                 for s in self.model.initial_state(1, height, width)]
        return (bin_, torch.zeros(1), *state)

    def dynamic_axes(self) -> dict[str, dict[int, str]]:
        """Symbolic H/W for bin and flow; a state dim "H/8" becomes the dim_param "H/8"."""
        axes = {INPUT_BIN: {2: "H", 3: "W"}, OUTPUT_FLOW: {2: "H", 3: "W"}}
        for name, shape in self.state_spec:
            dims = {i: d.strip() for i, d in enumerate(shape.split(",")) if not d.strip().isdigit()}
            axes[state_input_name(name)] = dims
            axes[state_output_name(name)] = dims
        return axes
