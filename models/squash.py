"""Actions squashed into the action bounds, and the Gaussian log-likelihood of dataset actions.

a = low + (tanh(u) + 1)/2 · (high − low) with u ~ N(μ, σ²); log π(a) = log N(u; μ, σ) −
log |da/du|, da/du = (high − low)/2 · (1 − tanh² u).
"""

from __future__ import annotations

import math

import torch

from pipelines import features as F

LOW, HIGH = F.ACTION_LOW, F.ACTION_HIGH
HALF_RANGE = (HIGH - LOW) / 2.0
LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0
_EPS = 1e-6


def squash(u: torch.Tensor) -> torch.Tensor:
    return LOW + (torch.tanh(u) + 1.0) * HALF_RANGE


def unsquash(a: torch.Tensor) -> torch.Tensor:
    y = ((a - LOW) / HALF_RANGE - 1.0).clamp(-1.0 + _EPS, 1.0 - _EPS)
    return torch.atanh(y)


def log_prob(mu: torch.Tensor, log_std: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
    """log π(a | s) of actions a already in the bounds; all shapes (..., 1) → (...)."""
    u = unsquash(a)
    std = log_std.exp()
    normal = -0.5 * ((u - mu) / std) ** 2 - log_std - 0.5 * math.log(2 * math.pi)
    jac = torch.log(HALF_RANGE * (1 - torch.tanh(u) ** 2) + _EPS)
    return (normal - jac).squeeze(-1)
