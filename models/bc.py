"""Behaviour cloning: a deterministic actor regressed onto the dataset's actions (Table 3: lr 1e-4).

Loss, per seed: L = E[(π(s) − a)²], π squashed into the action bounds.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from models.algorithm import Algorithm, AlgorithmConfig
from models.ensemble import EnsembleMLP
from models.squash import squash


@dataclass(frozen=True)
class BCConfig(AlgorithmConfig):
    """BC's hyperparameters."""

    #: Learning rate (Adam), Table 3.
    lr: float = 1e-4


class BC(Algorithm):
    name = "bc"
    config_class = BCConfig
    precisions = ("fp32", "bf16")

    def build(self) -> None:
        c = self.config
        self.actor = EnsembleMLP(self.members, self.state_dim, 1, c.hidden)
        for e, seed in enumerate(c.seeds):
            self.actor.reset_member(e, torch.Generator().manual_seed(seed))
        self.opt = self.adam(self.actor.parameters(), "lr")

    def modules(self) -> dict[str, torch.nn.Module]:
        return {"actor": self.actor}

    def deterministic(self, s: torch.Tensor) -> torch.Tensor:
        return squash(self.actor(s))

    def update(self, s, a, r, s2, terminal) -> dict[str, float]:
        with self.autocast():
            out = self.actor(s)
        loss = ((squash(out.float()) - a) ** 2).mean(dim=(1, 2)).sum()
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        self.opt.step()
        return {"loss": loss.item() / self.members}
