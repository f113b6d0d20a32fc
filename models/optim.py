"""Adam with a learning rate per ensemble member: the optimizer of an ensemble whose members are
different trials of a study (each its own actor and critic learning rates, `models.algorithm`).

torch's Adam takes one learning rate per parameter group, and an ensemble's member e lives in
slice e of every parameter (shapes (E, …), or (2E, …) for twin critics laid out as member 2e + j),
so the rate is a tensor broadcast over those slices. The update is torch's Adam (Kingma & Ba,
with bias correction, no weight decay, no amsgrad): m ← β1·m + (1 − β1)·g, v ← β2·v + (1 − β2)·g²,
p ← p − lr_e/(1 − β1ᵗ) · m / (√v/√(1 − β2ᵗ) + ε); a test checks it against torch's own.
"""

from __future__ import annotations

import math

import torch


class MemberAdam:
    """Adam over ensemble parameters with `lr[e]` for member e."""

    def __init__(self, params, lr: torch.Tensor, betas: tuple[float, float] = (0.9, 0.999), eps: float = 1e-8):
        self.params = [p for p in params]
        self.lr = lr.detach().to(torch.float32)
        self.betas, self.eps, self.t = betas, eps, 0
        self.exp_avg = [torch.zeros_like(p) for p in self.params]
        self.exp_avg_sq = [torch.zeros_like(p) for p in self.params]
        members = len(self.lr)
        # Each parameter's rate, shaped to broadcast over its member slices (twins share their seed's rate).
        self._rates = [self._rate(p, members) for p in self.params]

    def _rate(self, p: torch.Tensor, members: int) -> torch.Tensor:
        per_slice = self.lr if p.shape[0] == members else self.lr.repeat_interleave(p.shape[0] // members)
        return per_slice.to(p.device).view(-1, *([1] * (p.dim() - 1)))

    def zero_grad(self, set_to_none: bool = True) -> None:
        for p in self.params:
            p.grad = None

    @torch.no_grad()
    def step(self) -> None:
        b1, b2 = self.betas
        self.t += 1
        bc1, bc2_sqrt = 1 - b1 ** self.t, math.sqrt(1 - b2 ** self.t)
        for p, m, v, rate in zip(self.params, self.exp_avg, self.exp_avg_sq, self._rates):
            if p.grad is None:
                continue
            g = p.grad
            m.lerp_(g, 1 - b1)
            v.mul_(b2).addcmul_(g, g, value=1 - b2)
            denom = (v.sqrt() / bc2_sqrt).add_(self.eps)
            p.addcdiv_(m * (rate * (-1.0 / bc1)), denom)

    def reduced(self, params, keep: list[int]) -> "MemberAdam":
        """This optimizer for the ensemble reduced to members `keep` (`params`: the reduced
        parameters, in the same order): its moments and step count carried over, member by member."""
        out = MemberAdam(params, self.lr[keep], self.betas, self.eps)
        out.t = self.t
        members = len(self.lr)
        for k, p in enumerate(self.params):
            rows = _rows(keep, p.shape[0] // members)
            out.exp_avg[k].copy_(self.exp_avg[k][rows])
            out.exp_avg_sq[k].copy_(self.exp_avg_sq[k][rows])
        return out


def _rows(keep: list[int], per_member: int) -> list[int]:
    """The leading-dimension rows of members `keep` when each member has `per_member` rows."""
    return [per_member * e + j for e in keep for j in range(per_member)]
