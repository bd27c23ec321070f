"""K independent MLPs as one network: every weight has a leading population axis and each layer is
one ``torch.baddbmm`` over it, so K small policies cost a few large matrix products instead of K
rounds of small ones (the per-call overhead that bounds SB3 on a CPU).

A loss that is a sum of member losses gives each member's slice exactly its own gradient, and Adam
is elementwise, so one Adam over the stacked parameters is K independent Adams (same step counts).
"""

from __future__ import annotations

from typing import Iterator, Sequence

import torch
from torch import nn


class BatchedMLP(nn.Module):
    """``len(generators)`` MLPs of layer ``sizes`` with ``activation`` (relu or tanh) between
    layers: (M, B, in) -> (M, B, out). Member m is initialised from ``generators[m]`` alone, so its
    weights do not depend on the other members: without ``gains`` like ``nn.Linear``
    (U(±1/sqrt(fan_in)) for weights and biases, SB3's SAC init); with ``gains`` (one per layer)
    orthogonal weights of those gains and zero biases (SB3's ``ActorCriticPolicy`` init)."""

    def __init__(self, sizes: Sequence[int], generators: Sequence[torch.Generator], activation: str = "relu",
                 gains: Sequence[float] | None = None):
        super().__init__()
        self.sizes, self.activation = [int(s) for s in sizes], activation
        self.weights, self.biases = nn.ParameterList(), nn.ParameterList()
        for layer, (fan_in, fan_out) in enumerate(zip(self.sizes[:-1], self.sizes[1:])):
            if gains is None:
                bound = fan_in ** -0.5
                draw = lambda shape: torch.stack([(torch.rand(shape, generator=g) * 2 - 1) * bound for g in generators])  # noqa: E731
                weight, bias = draw((fan_in, fan_out)), draw((1, fan_out))
            else:  # nn.Linear's (out, in) weight, orthogonal, stored transposed for x @ w
                weight = torch.stack([nn.init.orthogonal_(torch.empty(fan_out, fan_in), gains[layer], generator=g).T
                                      for g in generators])
                bias = torch.zeros(len(generators), 1, fan_out)
            self.weights.append(nn.Parameter(weight.contiguous()))
            self.biases.append(nn.Parameter(bias))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            if w.shape[0] == 1 and w.shape[2] == 1:
                # A lone member's one-output layer (a value head) would take torch's matrix-vector
                # path, whose rounding differs from the batched one: computed as a pair of which it
                # keeps the first, a member is bit-identical alone and in any population.
                x = torch.baddbmm(b.expand(2, -1, -1), x.expand(2, -1, -1), w.expand(2, -1, -1))[:1]
            else:
                x = torch.baddbmm(b, x, w)
            if i < last:  # in place: baddbmm's backward does not need its output
                x = x.relu_() if self.activation == "relu" else x.tanh_()
        return x


def stacked_state(modules: Sequence[dict[str, torch.Tensor]]) -> dict[str, torch.Tensor]:
    """Members' state dicts (each with a leading axis of its own rows) as one population state dict."""
    return {k: torch.cat([m[k] for m in modules]) for k in modules[0]}


def rows(state: dict[str, torch.Tensor], lo: int, hi: int) -> dict[str, torch.Tensor]:
    """Population rows ``lo:hi`` of a state dict (a member's share), copied out of the population."""
    return {k: v[lo:hi].clone() for k, v in state.items()}


def clip_grad_norm_per_member(params: Sequence[torch.Tensor], max_norm: float) -> torch.Tensor:
    """``torch.nn.utils.clip_grad_norm_`` for each member on its own: every parameter has a leading
    population axis, and member m's gradients are scaled by its own norm over all parameters, so
    clipping one member never depends on another's gradients. Returns the norms (M,)."""
    grads = [p.grad for p in params if p.grad is not None]
    m = grads[0].shape[0]
    # (M, tensors), reduced along its contiguous rows: a column reduction's order depends on M
    norms = torch.linalg.vector_norm(torch.stack([torch.linalg.vector_norm(g.reshape(m, -1), dim=1) for g in grads], 1), dim=1)
    scale = (max_norm / (norms + 1e-6)).clamp(max=1.0)  # torch's formula
    for g in grads:
        g.mul_(scale.view(m, *[1] * (g.dim() - 1)))
    return norms


class PopulationAgent(nn.Module):
    """An agent whose every tensor has a population axis: each member's share of it (weights, Adam
    moments and step) can be taken out for its pieces and its stage and put back on a resume.
    Subclasses set ``optimizers`` and list their tensors in ``_parts``."""

    optimizers: dict[str, torch.optim.Optimizer]

    def _parts(self) -> Iterator[tuple[str, torch.Tensor, int, str | None]]:
        """(name, tensor, rows per member, name of its optimizer or None) of every population tensor."""
        raise NotImplementedError

    def member_state(self, i: int) -> dict[str, torch.Tensor]:
        """Member ``i``'s weights, Adam moments and Adam step, as one flat dict of tensors."""
        out = {}
        for name, p, r, opt in self._parts():
            state = {"": p.detach()}
            if opt is not None and p in self.optimizers[opt].state:
                adam = self.optimizers[opt].state[p]
                state.update({".exp_avg": adam["exp_avg"], ".exp_avg_sq": adam["exp_avg_sq"]})
                out[f"{opt}.step"] = adam["step"].clone()
            out.update({name + k: v for k, v in rows(state, r * i, r * (i + 1)).items()})
        return out

    def load_members(self, states: Sequence[dict[str, torch.Tensor]]) -> None:
        """The inverse of ``member_state`` over all members, in order."""
        state = stacked_state([{k: v for k, v in s.items() if not k.endswith(".step")} for s in states])
        with torch.no_grad():
            for name, p, _, opt in self._parts():
                p.copy_(state[name])
                if opt is not None and f"{name}.exp_avg" in state:
                    self.optimizers[opt].state[p] = {"step": states[0][f"{opt}.step"].clone(),
                                                     "exp_avg": state[f"{name}.exp_avg"].clone(),
                                                     "exp_avg_sq": state[f"{name}.exp_avg_sq"].clone()}
                elif opt is not None:  # saved before its first step: no moments yet
                    self.optimizers[opt].state.pop(p, None)
