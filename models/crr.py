"""Critic Regularized Regression (Wang et al., NeurIPS 2020), with the paper's Table 3 settings.

Losses, per seed (E seeds trained as one ensemble; shapes (E, B, ·)):
- critics (twin, j = 1, 2): L_Q = E[(Q_j(s, a) − y)²], y = r + γ (1 − terminal) min_j Q'_j(s', a'),
  a' ~ π(·|s'), Q' the target critics;
- actor: L_π = −E[ f(A(s, a)) · log π(a|s) ], with the advantage estimated from m sampled policy
  actions A(s, a) = Q(s, a) − (1/m) Σ_k Q(s, a_k), a_k ~ π(·|s), Q = min over the twins, and
  f = min(exp(A / β), weight_cap) ("exp") or 1[A > 0] ("binary"); the weights carry no gradient.
The actor is a Gaussian squashed into the action bounds (`models.squash`); acting deterministically
uses the squashed mean. Terminal transitions do not bootstrap; truncated ones do (d3rlpy keeps
terminals and timeouts apart for the same reason).
With precision "bf16" (`Algorithm.autocast`) the network passes run in bfloat16 (2.5x the fp32
seed-steps/s on a CPU with AMX, many times slower on one without bf16 in hardware: the pipeline picks,
`models.hardware.default_precision`); fp32 is the maths above exactly.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from models.algorithm import MEMBER_LOSSES, Algorithm, AlgorithmConfig
from models.ensemble import EnsembleMLP, fuses
from models.squash import LOG_STD_MAX, LOG_STD_MIN, log_prob, squash


@dataclass(frozen=True)
class CRRConfig(AlgorithmConfig):
    """CRR's hyperparameters; defaults are the paper's Table 3 (and d3rlpy's for what it leaves out)."""

    #: Actor learning rate (Adam).
    actor_lr: float = 1e-4
    #: Critic learning rate (Adam).
    critic_lr: float = 1e-4
    #: Discount factor γ.
    gamma: float = 0.99
    #: Temperature β of the exponential advantage weights.
    beta: float = 0.5
    #: Cap on exp(A / β), keeping the regression stable (CRR paper: 20).
    weight_cap: float = 20.0
    #: "exp" or "binary" advantage weights.
    advantage_type: str = "exp"
    #: Policy actions sampled to estimate the value V(s) in the advantage.
    n_action_samples: int = 4
    #: "hard": copy the critics into their targets every `target_update_interval` steps;
    #: "soft": Polyak averaging with `tau` every step.
    target_update_type: str = "hard"
    #: Steps between hard target updates (Table 3: 300).
    target_update_interval: int = 300
    #: Target network synchronisation coefficient for soft updates (Table 3: 0.001).
    tau: float = 0.001

    def __post_init__(self):
        super().__post_init__()
        if self.advantage_type not in ("exp", "binary"):
            raise ValueError(f"advantage_type must be 'exp' or 'binary', got {self.advantage_type!r}")
        if self.target_update_type not in ("hard", "soft"):
            raise ValueError(f"target_update_type must be 'hard' or 'soft', got {self.target_update_type!r}")


class CRR(Algorithm):
    name = "crr"
    config_class = CRRConfig
    precisions = ("fp32", "bf16")
    #: The paper's search space (§5.1) but the batch size, which one ensemble shares.
    per_member = ("actor_lr", "critic_lr", "gamma", "beta")
    member_views = True

    def build(self) -> None:
        c, E, D = self.config, self.members, self.state_dim
        self.actor = EnsembleMLP(E, D, 2, c.hidden)
        self.critic = EnsembleMLP(2 * E, D + 1, 1, c.hidden)  # member 2e + j: twin j of seed e
        self.critic_target = EnsembleMLP(2 * E, D + 1, 1, c.hidden)
        for e, seed in enumerate(c.seeds):
            self.actor.reset_member(e, torch.Generator().manual_seed(seed), self.input_rows(e))
            for j in range(2):
                self.critic.reset_member(2 * e + j, torch.Generator().manual_seed(1_000 * (j + 1) + seed),
                                         self.input_rows(e, extra=1))
        self.critic_target.load_state_dict(self.critic.state_dict())
        self.critic_target.requires_grad_(False)
        self.actor_opt = self.adam(self.actor.parameters(), "actor_lr")
        self.critic_opt = self.adam(self.critic.parameters(), "critic_lr")
        self._keep_extra(list(range(E)))

    def _keep_extra(self, keep: list[int]) -> None:
        # γ and β as (E, 1) columns: each member's own return horizon and temperature.
        self.gamma = self.member_value("gamma").view(-1, 1)
        self.beta = self.member_value("beta").view(-1, 1)

    def _optimized_modules(self) -> dict[str, list]:
        return {"actor_opt": [self.actor], "critic_opt": [self.critic]}

    def modules(self) -> dict[str, torch.nn.Module]:
        return {"actor": self.actor, "critic": self.critic, "critic_target": self.critic_target}

    def _dist(self, s: torch.Tensor):
        out = self.actor(s).float()  # (E, B, 2); float() undoes a bf16 autocast, a no-op in fp32
        return out[..., :1], out[..., 1:].clamp(LOG_STD_MIN, LOG_STD_MAX)

    @staticmethod
    def _sample(mu: torch.Tensor, log_std: torch.Tensor, eps: torch.Tensor) -> torch.Tensor:
        return squash(mu + log_std.exp() * eps)

    def deterministic(self, s: torch.Tensor) -> torch.Tensor:
        mu, _ = self._dist(s)
        return squash(mu)

    def update(self, s, a, r, s2, terminal) -> dict[str, float]:
        c, E, B, m = self.config, self.members, s.shape[1], self.config.n_action_samples
        # The step's Gaussian draws in one call per member: ε[:, :B] for a', then B for each a_k.
        eps = self.noise(torch.Size((E, (1 + m) * B, 1)))
        # Critics: TD(0) towards the twin-minimum of the targets at a policy action.
        with torch.no_grad(), self.autocast():
            a2 = self._sample(*self._dist(s2), eps[:, :B])
            q_next = self.twin_q(self.critic_target, s2, a2).min(dim=1).values  # (E, B)
            y = r + self.gamma * (1.0 - terminal) * q_next
        with self.autocast():
            q = self.twin_q(self.critic, s, a)  # (E, 2, B)
        critic_losses = ((q - y.unsqueeze(1)) ** 2).mean(dim=2).sum(dim=1)  # (E,): each seed's twins
        critic_loss = critic_losses.sum()
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_opt.step()
        # Actor: advantage-weighted regression onto the dataset's actions. The critics' values of
        # the dataset's action and the m policy actions in one pass over (1 + m)·B rows (row k·B +
        # b: action k at state b, k = 0 the dataset's), which from 1,024 rows goes member by member
        # (`models.ensemble`): under bf16 the fused op, the same bits as 1 + m passes of B rows, 1.15x
        # faster at 5 and 20 seeds; in fp32 `addmm`, 1.1x at 5 seeds on an AVX2 CPU. Below that (or
        # on a GPU), 1 + m batched passes of B rows: one batched pass of 5B rows is slower, its
        # activations falling out of the cache (87 vs 108 seed-steps/s in fp32 on a Xeon).
        with self.autocast():
            mu, log_std = self._dist(s)
        with torch.no_grad(), self.autocast():
            acts = [a, *[self._sample(mu, log_std, eps[:, (1 + k) * B:(2 + k) * B]) for k in range(m)]]
            if fuses((1 + m) * B, self.device, self.precision):
                q = self.twin_q(self.critic, s.repeat(1, 1 + m, 1), torch.cat(acts, dim=1)).min(dim=1).values
                q = q.view(E, 1 + m, B).unbind(1)  # (E, B) each
            else:
                q = [self.twin_q(self.critic, s, x).min(dim=1).values for x in acts]
            adv = q[0] - torch.stack(q[1:]).mean(dim=0)
            if c.advantage_type == "exp":
                weight = torch.exp(adv / self.beta).clamp(max=c.weight_cap)
            else:
                weight = (adv > 0).float()
        actor_losses = -(log_prob(mu, log_std, a) * weight).mean(dim=1)  # (E,)
        actor_loss = actor_losses.sum()
        self.actor_opt.zero_grad(set_to_none=True)
        actor_loss.backward()
        self.actor_opt.step()
        self._sync_targets()
        return {"critic_loss": critic_loss.item() / E, "actor_loss": actor_loss.item() / E,
                "weight_mean": weight.mean().item(),
                MEMBER_LOSSES: {"critic_loss": critic_losses.detach(), "actor_loss": actor_losses.detach()}}

    def _sync_targets(self) -> None:
        c = self.config
        if c.target_update_type == "soft":
            self.polyak(((self.critic_target, self.critic),), c.tau)
        elif self.steps % c.target_update_interval == 0:
            self.critic_target.load_state_dict(self.critic.state_dict())
