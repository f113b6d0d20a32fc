"""Networks of several independent seeds evaluated as one batched computation.

A layer holds weights of shape (E, in, out) for E members and maps (E, B, in) to (E, B, out)
with one `baddbmm`; members never share parameters or gradients, so training E seeds together
gives, up to floating-point summation order, what training them one by one gives — but at
the cost of one small-matrix kernel instead of E (STACK-NOTES: ten 2×256 MLPs batched cost
about 0.6 ms each per step against 1.3 ms alone).

A pass without gradients under bf16 autocast on many rows per member (BCQ's target: n = 10
generator actions for each of the batch's states) goes member by member through oneDNN's fused
linear + ReLU (`torch.ops.mkldnn._linear_pointwise`, what torch.compile's CPU backend emits for that
pattern): the bias and the ReLU are applied to the matmul's fp32 accumulators instead of in two
more passes over a bf16 tensor too large for the cache. It gives the same bits as the batched
pass (the same oneDNN bf16 matmul, and ReLU commutes with rounding; tests/models/
test_ensemble_fused.py), 2-3x faster from 1,024 rows per member, slower below 512 (measured here,
one thread: (6, 2,560, ·) 12.3 → 4.1 ms, (10, 1,024) 5.3 → 3.9 ms, (10, 256) 1.6 → 2.4 ms). The op
is private, so it is probed once and the batched pass is kept where it is missing or fails.

In fp32 the same passes go member by member through `addmm` (torch's 2-D matmul with the bias),
the ReLU in place: on an AVX2-only CPU (AMD EPYC, no bf16 in hardware, where fp32 is the default
precision, `models.hardware.default_precision`) a batched `baddbmm` over (E, 2,560, ·) runs at
half the 2-D kernel's speed (measured, one thread: (5, 2,560) rows 47.8 → 23.8 ms, (10, 1,280)
31.6 → 22.5 ms; no gain at 256 rows with gradients): BCQ 1.25-1.4x, CRR 1.1x seed-steps/s. Its
summation order is not the batched kernel's (differences of about 3e-6), but a member's pass is the
same computation alone as in any ensemble, so the ensemble stays its lone members.

A layer with one output (a critic's value, BCQ's decoded or perturbed action) goes member by member
through `addmm` in fp32 on the CPU, with or without gradients: batched matmuls with one output
column fall on a slow kernel (measured, one thread, (10, 256, 256) × (10, 256, 1): the pass 0.82 →
0.16 ms, its weight gradient 1.03 → 0.14 ms, its input gradient 0.69 → 0.23 ms; CRR 1.02-1.12x and
BCQ 0.94-1.05x seed-steps/s, pairwise medians of A/B runs in one process). Under bf16 autocast the
batched kernel is the faster one and is kept.
"""

from __future__ import annotations

import functools
import math

import torch
from torch import nn

#: Rows per member from which a no-grad pass goes member by member (see the module docstring).
FUSED_MIN_ROWS = 1024


@functools.cache
def _linear_pointwise():
    """oneDNN's fused linear + activation, if this torch and CPU have it and it gives the batched
    pass's bits on a probe; else None."""
    op = getattr(getattr(torch.ops, "mkldnn", None), "_linear_pointwise", None)
    if op is None or not torch.backends.mkldnn.is_available():
        return None
    try:
        if not torch.ops.mkldnn._is_mkldnn_bf16_supported():
            return None
        g = torch.Generator().manual_seed(0)
        x, w, b = (torch.randn(shape, generator=g).to(torch.bfloat16) for shape in ((64, 32), (32, 16), (1, 16)))
        ref = torch.baddbmm(b[None], x[None], w[None]).relu_()[0]
        out = op(x, w.t(), b[0], "relu", [], "")  # the weight as `_forward_fused` passes it: a transposed view
    except (RuntimeError, AttributeError):
        return None
    return op if torch.equal(out, ref) else None


def _bf16_autocast() -> bool:
    return torch.is_autocast_enabled("cpu") and torch.get_autocast_dtype("cpu") == torch.bfloat16


def fuses(rows: int, device: torch.device, precision: str) -> bool:
    """Whether a no-grad pass of `rows` rows per member on `device` in `precision` goes member by
    member (the module docstring): what an update may shape its passes by (`models.crr`)."""
    if device.type != "cpu" or rows < FUSED_MIN_ROWS:
        return False
    return precision == "fp32" or _linear_pointwise() is not None


def _fused(x: torch.Tensor) -> bool:
    """Whether this pass goes member by member: no gradient, and `fuses` in this pass's precision."""
    if x.dim() != 3 or torch.is_grad_enabled():
        return False
    if _bf16_autocast():
        return fuses(x.shape[1], x.device, "bf16")
    return x.dtype == torch.float32 and not torch.is_autocast_enabled("cpu") and fuses(x.shape[1], x.device, "fp32")


def _linear(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor) -> torch.Tensor:
    """x (E, B, in) times weight (E, in, out) plus bias (E, 1, out); one output member by member in
    fp32 on the CPU (the module docstring). `unbind` and `stack` keep autograd's backward to one
    matmul per member, no full-size zero gradient per slice."""
    if weight.shape[2] == 1 and x.device.type == "cpu" and x.dtype == torch.float32 \
            and not torch.is_autocast_enabled("cpu"):
        return torch.stack([torch.addmm(b, xe, w) for xe, w, b in zip(x.unbind(0), weight.unbind(0), bias.unbind(0))])
    return torch.baddbmm(bias, x, weight)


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
        return _linear(x, self.weight, self.bias)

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

    def forward_every(self, x: torch.Tensor, start: int, step: int, frozen: bool = False) -> torch.Tensor:
        """The pass of members start, start + step, … only (x: (E/step, B, in)): e.g. the first twin
        of each seed's critics, where a loss needs only that one (half the work of both). `frozen`:
        the gradient flows to x only, none into these weights — an actor's loss through its critic,
        whose weight gradients would be thrown away (a third less backward work)."""
        def params(layer):
            w, b = layer.weight[start::step], layer.bias[start::step]
            return (w.detach(), b.detach()) if frozen else (w, b)

        for layer in self.layers[:-1]:
            x = _linear(x, *params(layer)).relu_()
        return _linear(x, *params(self.layers[-1]))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if _fused(x):
            return self._forward_fused(x) if _bf16_autocast() else self._forward_by_member(x)
        for layer in self.layers[:-1]:
            # In place: baddbmm's backward needs its inputs, not its output, so autograd allows it,
            # and it saves allocating and writing a second (E, B, hidden) tensor per layer.
            x = layer(x).relu_()
        return self.layers[-1](x)

    def _forward_by_member(self, x: torch.Tensor) -> torch.Tensor:
        """The no-grad fp32 pass member by member through `addmm` (module docstring)."""
        last, outs = len(self.layers) - 1, []
        for e in range(x.shape[0]):
            h = x[e]
            for i, layer in enumerate(self.layers):
                h = torch.addmm(layer.bias[e], h, layer.weight[e])
                if i < last:
                    h.relu_()
            outs.append(h)
        return torch.stack(outs)

    def _forward_fused(self, x: torch.Tensor) -> torch.Tensor:
        """The no-grad bf16 pass member by member through the fused linear + ReLU (module docstring)."""
        op, last = _linear_pointwise(), len(self.layers) - 1
        # Weights cast to bf16 as they lie, (E, in, out), and passed as (out, in) views: a transposing
        # copy costs ten times the plain cast on (38, 256, 256) (3.1 against 0.25 ms here), and the
        # op gives the same bits either way (probed, `_linear_pointwise`).
        params = [(layer.weight.to(torch.bfloat16), layer.bias.to(torch.bfloat16).flatten(1)) for layer in self.layers]
        x = x.to(torch.bfloat16)
        outs = []
        for e in range(x.shape[0]):
            h = x[e]
            for i, (w, b) in enumerate(params):
                h = op(h, w[e].t(), b[e], "relu" if i < last else "none", [], "")
            outs.append(h)
        return torch.stack(outs)
