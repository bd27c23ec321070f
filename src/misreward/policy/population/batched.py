"""K independent MLPs as one network: every weight has a leading population axis and each layer is
one ``torch.baddbmm`` over it, so K small policies cost a few large matrix products instead of K
rounds of small ones (the per-call overhead that bounds SB3 on a CPU).

A loss that is a sum of member losses gives each member's slice exactly its own gradient, and Adam
is elementwise, so one Adam over the stacked parameters is K independent Adams (same step counts).
"""

from __future__ import annotations

from typing import Sequence

import torch
from torch import nn


class BatchedMLP(nn.Module):
    """``len(generators)`` MLPs of layer ``sizes`` with ReLU between layers: (M, B, in) -> (M, B, out).

    Member m is initialised from ``generators[m]`` alone, like ``nn.Linear`` (U(±1/sqrt(fan_in))
    for weights and biases, SB3's SAC init), so its weights do not depend on the other members."""

    def __init__(self, sizes: Sequence[int], generators: Sequence[torch.Generator]):
        super().__init__()
        self.sizes = [int(s) for s in sizes]
        self.weights, self.biases = nn.ParameterList(), nn.ParameterList()
        for fan_in, fan_out in zip(self.sizes[:-1], self.sizes[1:]):
            bound = fan_in ** -0.5
            draw = lambda shape: torch.stack([(torch.rand(shape, generator=g) * 2 - 1) * bound for g in generators])  # noqa: E731
            self.weights.append(nn.Parameter(draw((fan_in, fan_out))))
            self.biases.append(nn.Parameter(draw((1, fan_out))))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            x = torch.baddbmm(b, x, w)
            if i < last:
                x = x.relu_()  # in place: baddbmm's backward does not need its output
        return x


def stacked_state(modules: Sequence[dict[str, torch.Tensor]]) -> dict[str, torch.Tensor]:
    """Members' state dicts (each with a leading axis of its own rows) as one population state dict."""
    return {k: torch.cat([m[k] for m in modules]) for k in modules[0]}


def rows(state: dict[str, torch.Tensor], lo: int, hi: int) -> dict[str, torch.Tensor]:
    """Population rows ``lo:hi`` of a state dict (a member's share), copied out of the population."""
    return {k: v[lo:hi].clone() for k, v in state.items()}
