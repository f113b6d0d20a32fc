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

    def reset_member(self, e: int, generator: torch.Generator, rows: list[int] | None = None) -> None:
        """nn.Linear's default initialisation (uniform ±1/sqrt(in)), from member e's own generator.
        `rows`: the inputs member e reads (the others get zero weights, and with their inputs held
        at zero they stay zero): drawn exactly as a lone layer of len(rows) inputs draws them."""
        d_in, d_out = self.weight.shape[1:]
        fan_in = d_in if rows is None else len(rows)
        bound = 1.0 / math.sqrt(fan_in)
        with torch.no_grad():
            w = torch.rand((fan_in, d_out), generator=generator) * 2 * bound - bound
            if rows is None:
                self.weight[e].copy_(w)
            else:
                self.weight[e].zero_()
                self.weight[e, rows] = w
            self.bias[e].copy_(torch.rand(self.bias.shape[1:], generator=generator) * 2 * bound - bound)

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # x: (E, B, in) -> (E, B, out)
        return torch.baddbmm(self.bias, x, self.weight)

    def select_members(self, rows: torch.Tensor) -> None:
        """Keep members `rows` only (new parameters: optimizers must be rebuilt on them)."""
        self.weight = nn.Parameter(self.weight.detach()[rows].clone(), requires_grad=self.weight.requires_grad)
        self.bias = nn.Parameter(self.bias.detach()[rows].clone(), requires_grad=self.bias.requires_grad)


class EnsembleMLP(nn.Module):
    """E independent MLPs d_in → hidden… → d_out with ReLU, as one module."""

    def __init__(self, members: int, d_in: int, d_out: int, hidden: tuple[int, ...]):
        super().__init__()
        dims = (d_in, *hidden, d_out)
        self.layers = nn.ModuleList(EnsembleLinear(members, a, b) for a, b in zip(dims[:-1], dims[1:]))
        self.members = members

    def reset_member(self, e: int, generator: torch.Generator, in_rows: list[int] | None = None) -> None:
        """Member e's initialisation; `in_rows`: the inputs it reads (`EnsembleLinear.reset_member`)."""
        for i, layer in enumerate(self.layers):
            layer.reset_member(e, generator, in_rows if i == 0 else None)

    def select_members(self, rows: torch.Tensor) -> None:
        for layer in self.layers:
            layer.select_members(rows)
        self.members = len(rows)

    def forward_every(self, x: torch.Tensor, start: int, step: int) -> torch.Tensor:
        """The pass of members start, start + step, … only (x: (E/step, B, in)): e.g. the first twin
        of each seed's critics, where a loss needs only that one (half the work of both)."""
        for layer in self.layers[:-1]:
            x = torch.baddbmm(layer.bias[start::step], x, layer.weight[start::step]).relu_()
        last = self.layers[-1]
        return torch.baddbmm(last.bias[start::step], x, last.weight[start::step])

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        for layer in self.layers[:-1]:
            # In place: baddbmm's backward needs its inputs, not its output, so autograd allows it,
            # and it saves allocating and writing a second (E, B, hidden) tensor per layer.
            x = layer(x).relu_()
        return self.layers[-1](x)
