"""Twin Delayed DDPG (Fujimoto, van Hoof and Meger, ICML 2018), with the paper's Table 3 settings.

Losses, per seed (E seeds trained as one ensemble; shapes (E, B, ·), H the action half range,
3.55 m/s²):
- critics (twin, j = 1, 2): L_Q = Σ_j E[(Q_j(s, a) − y)²], y = r + γ (1 − terminal) min_j Q'_j(s', ã),
  ã = clip(π'(s') + clip(ε, −c, c), low, high), ε ~ N(0, σ²) — target policy smoothing with
  σ = policy_noise · H and c = noise_clip · H (TD3's 0.2 and 0.5 on actions in [−1, 1]);
- actor, every `policy_delay` critic steps: L_π = −E[Q_1(s, π(s))], then Polyak averaging of π'
  and Q' with τ.
The actor is deterministic, squashed into the action bounds (`models.squash`).

`update` is one TD3 gradient step on a replay batch, whatever filled it: `models.online.train_online`
collects the transitions in the SUMO environment (the paper's online TD3 baseline), and
`Algorithm.fit` runs the same step on an offline dataset (used by the tests). The exploration noise
and the online sizes belong to the loop (`models.online.OnlineConfig`), not to this config.

Choices against the papers, on purpose: networks have the config's `hidden` layers (paper §5.1:
2 × 256 ReLU; TD3's code uses 256-256 too, its paper 400-300). Terminal transitions do not
bootstrap; truncated ones do (as in `models.crr`).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from models.algorithm import Algorithm, AlgorithmConfig
from models.ensemble import EnsembleMLP
from models.squash import HALF_RANGE, HIGH, LOW, squash


@dataclass(frozen=True)
class TD3Config(AlgorithmConfig):
    """TD3's hyperparameters; defaults are the paper's Table 3, the rest the TD3 paper's."""

    #: Actor learning rate (Adam), Table 3: 0.0003.
    actor_lr: float = 3e-4
    #: Critic learning rate (Adam), Table 3: 0.0003.
    critic_lr: float = 3e-4
    #: Discount factor γ, Table 3: 0.99.
    gamma: float = 0.99
    #: Target networks' Polyak coefficient τ, Table 3: 0.005.
    tau: float = 0.005
    #: Std of the target policy smoothing noise, as a fraction of the action half range (TD3: 0.2).
    policy_noise: float = 0.2
    #: Clip of the smoothing noise, as a fraction of the action half range (TD3: 0.5).
    noise_clip: float = 0.5
    #: Critic steps per actor and target update (TD3: 2).
    policy_delay: int = 2

    def __post_init__(self):
        super().__post_init__()
        if self.policy_delay < 1:
            raise ValueError(f"policy_delay must be positive, got {self.policy_delay}")
        if self.policy_noise < 0.0 or self.noise_clip < 0.0:
            raise ValueError(f"policy_noise and noise_clip must be non-negative, got "
                             f"{self.policy_noise} and {self.noise_clip}")


class TD3(Algorithm):
    name = "td3"
    config_class = TD3Config
    precisions = ("fp32", "bf16")

    def build(self) -> None:
        c, E, D = self.config, self.members, self.state_dim
        self.actor = EnsembleMLP(E, D, 1, c.hidden)
        self.actor_target = EnsembleMLP(E, D, 1, c.hidden)
        self.critic = EnsembleMLP(2 * E, D + 1, 1, c.hidden)  # member 2e + j: twin j of seed e
        self.critic_target = EnsembleMLP(2 * E, D + 1, 1, c.hidden)
        for e, seed in enumerate(c.seeds):
            self.actor.reset_member(e, torch.Generator().manual_seed(seed))
            for j in range(2):
                self.critic.reset_member(2 * e + j, torch.Generator().manual_seed(1_000 * (j + 1) + seed))
        for target, net in ((self.actor_target, self.actor), (self.critic_target, self.critic)):
            target.load_state_dict(net.state_dict())
            target.requires_grad_(False)
        self.actor_opt = self.adam(self.actor.parameters(), "actor_lr")
        self.critic_opt = self.adam(self.critic.parameters(), "critic_lr")
        self._actor_loss = float("nan")  # the last actor loss, logged between delayed updates

    def modules(self) -> dict[str, torch.nn.Module]:
        return {"actor": self.actor, "actor_target": self.actor_target, "critic": self.critic,
                "critic_target": self.critic_target}

    def deterministic(self, s: torch.Tensor) -> torch.Tensor:
        return squash(self.actor(s))

    def update(self, s, a, r, s2, terminal) -> dict[str, float]:
        c, E = self.config, self.members
        # Critics: TD(0) towards the twin minimum at a smoothed target action.
        with torch.no_grad(), self.autocast():
            a2 = squash(self.actor_target(s2).float())  # (E, B, 1)
            eps = (self.noise(a2.shape) * c.policy_noise * HALF_RANGE).clamp(-c.noise_clip * HALF_RANGE,
                                                                                c.noise_clip * HALF_RANGE)
            q_next = self.twin_q(self.critic_target, s2, (a2 + eps).clamp(LOW, HIGH)).min(dim=1).values  # (E, B)
            y = r + c.gamma * (1.0 - terminal) * q_next
        with self.autocast():
            q = self.twin_q(self.critic, s, a)  # (E, 2, B)
        critic_loss = ((q - y.unsqueeze(1)) ** 2).mean(dim=2).sum()
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_opt.step()
        # Delayed actor and targets (`self.steps` counts this step already, as `fit` does).
        if self.steps % c.policy_delay == 0:
            with self.autocast():
                # Q_1 alone (members 0, 2, …: the first twin of each seed), its weights frozen: only
                # the actor learns from this loss, so neither the second twin nor the critic's weight
                # gradients are computed.
                q1 = self.critic.forward_every(torch.cat([s, squash(self.actor(s).float())], dim=-1), 0, 2,
                                               frozen=True)
            actor_loss = -q1.float().squeeze(-1).mean(dim=1).sum()
            self.actor_opt.zero_grad(set_to_none=True)
            actor_loss.backward()
            self.actor_opt.step()
            self._actor_loss = actor_loss.item() / E
            self.polyak(((self.critic_target, self.critic), (self.actor_target, self.actor)), c.tau)
        return {"critic_loss": critic_loss.item() / E, "actor_loss": self._actor_loss}
