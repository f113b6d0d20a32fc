"""Networks of several independent seeds evaluated as one batched computation.

A layer holds weights of shape (E, in, out) for E members and maps (E, B, in) to (E, B, out)
with one `baddbmm`; members never share parameters or gradients, so training E seeds together
gives, up to floating-point summation order, what training them one by one gives — but at
the cost of one small-matrix kernel instead of E (STACK-NOTES: ten 2×256 MLPs batched cost
about 0.6 ms each per step against 1.3 ms alone).
"""

from __future__ import annotations

import math

import torch
from torch import nn


class EnsembleLinear(nn.Module):
    def __init__(self, members: int, d_in: int, d_out: int):
        super().__init__()
        self.weight = nn.Parameter(torch.empty(members, d_in, d_out))
        self.bias = nn.Parameter(torch.empty(members, 1, d_out))

    def reset_member(self, e: int, generator: torch.Generator) -> None:
        """nn.Linear's default initialisation (uniform ±1/sqrt(in)), from member e's own generator."""
        bound = 1.0 / math.sqrt(self.weight.shape[1])
        with torch.no_grad():
            self.weight[e].copy_(torch.rand(self.weight.shape[1:], generator=generator) * 2 * bound - bound)
            self.bias[e].copy_(torch.rand(self.bias.shape[1:], generator=generator) * 2 * bound - bound)

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # x: (E, B, in) -> (E, B, out)
        return torch.baddbmm(self.bias, x, self.weight)


class EnsembleMLP(nn.Module):
    """E independent MLPs d_in → hidden… → d_out with ReLU, as one module."""

    def __init__(self, members: int, d_in: int, d_out: int, hidden: tuple[int, ...]):
        super().__init__()
        dims = (d_in, *hidden, d_out)
        self.layers = nn.ModuleList(EnsembleLinear(members, a, b) for a, b in zip(dims[:-1], dims[1:]))
        self.members = members

    def reset_member(self, e: int, generator: torch.Generator) -> None:
        for layer in self.layers:
            layer.reset_member(e, generator)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        for layer in self.layers[:-1]:
            # In place: baddbmm's backward needs its inputs, not its output, so autograd allows it,
            # and it saves allocating and writing a second (E, B, hidden) tensor per layer.
            x = layer(x).relu_()
        return self.layers[-1](x)
