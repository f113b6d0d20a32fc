"""Batch-Constrained deep Q-learning (Fujimoto, Meger and Precup, ICML 2019), continuous actions,
with the learning rates of the paper's Table 3.

Networks, per seed (E seeds trained as one ensemble; shapes (E, B, ·), L = 2 latent dimensions,
twice the action dimension as in the BCQ paper):
- generator G = a conditional VAE over the dataset's actions: encoder E(s, a) → (μ, log σ) of z,
  decoder D(s, z) → an action squashed into the bounds;
- perturbation actor ξ(s, a) ∈ [−Φ·H, Φ·H] (H the half range, 3.55 m/s²), applied as
  clip(a + ξ(s, a), low, high);
- twin critics Q_1, Q_2 with target copies Q'_j, and a target actor ξ'.
Losses, each step in this order (the reference implementation's):
- generator: L_G = E[(D(s, z) − a)²] + kl_weight · KL(N(μ, σ²) ‖ N(0, 1)), z = μ + σ ε;
- critics: L_Q = Σ_j E[(Q_j(s, a) − y)²], y = r + γ (1 − terminal) max_k [λ min_j Q'_j(s', a'_k) +
  (1 − λ) max_j Q'_j(s', a'_k)], with n actions a'_k = clip(ã_k + ξ'(s', ã_k)), ã_k = D(s', z_k),
  z_k ~ N(0, 1) clipped to [−latent_clip, latent_clip] (eq. 13 of the BCQ paper, λ = 0.75);
- actor: L_ξ = −E[Q_1(s, clip(ã + ξ(s, ã)))], ã = D(s, z) from the clipped prior (no gradient into G);
- Polyak averaging of Q' and ξ' with τ after every step.
Acting picks, among n perturbed generator actions, the one with the highest Q_1.

Choices against the papers, on purpose:
- Acting is deterministic: the n latent points are fixed per member (z_0 = 0, the prior's mode,
  and n − 1 draws from a generator seeded by the member's seed, clipped like the prior), where BCQ
  draws fresh z at each decision. Training still samples (from the member's seeded stream). The
  fixed set makes `deterministic(s)` a function of s, so a checkpoint reloads to the same actions.
- Every network has the config's `hidden` layers (paper §5.1: 2 × 256 ReLU) where the BCQ code uses
  400-300 for ξ and Q and 750-750 for the VAE; the act-time sample count is n = 10 like the target's
  (the BCQ code uses 100 at act time).
- Φ is a fraction of the half range (perturbations span Φ of the whole range), as BCQ's Φ = 0.05 on
  actions scaled to [−1, 1].
- Terminal transitions do not bootstrap; truncated ones do (as in `models.crr`).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from models.algorithm import Algorithm, AlgorithmConfig
from models.ensemble import EnsembleMLP
from models.squash import HALF_RANGE, HIGH, LOW, squash

#: Bounds of the encoder's log σ (the BCQ reference code's), keeping σ from vanishing or exploding.
_LOG_STD_MIN, _LOG_STD_MAX = -4.0, 15.0


@dataclass(frozen=True)
class BCQConfig(AlgorithmConfig):
    """BCQ's hyperparameters; rates are the paper's Table 3, the rest the BCQ paper's."""

    #: Perturbation actor ξ learning rate (Adam), Table 3: 0.001.
    actor_lr: float = 1e-3
    #: Critic learning rate (Adam), Table 3: 0.001.
    critic_lr: float = 1e-3
    #: Generator (VAE, "imitator") learning rate (Adam), Table 3: 0.001.
    imitator_lr: float = 1e-3
    #: Discount factor γ, Table 3: 0.99.
    gamma: float = 0.99
    #: Target networks' Polyak coefficient τ, every step (BCQ paper: 0.005).
    tau: float = 0.005
    #: λ of the clipped double-Q target: λ·min + (1 − λ)·max over the twins (BCQ paper: 0.75).
    lam: float = 0.75
    #: Generator actions n sampled at s' for the target and evaluated when acting (BCQ paper: 10).
    n_action_samples: int = 10
    #: Maximum perturbation Φ as a fraction of the action half range H: |ξ| ≤ Φ·H, so the
    #: perturbations span Φ of the range [−4.5, 2.6] m/s² (BCQ paper: Φ = 0.05 on actions in [−1, 1]).
    max_perturbation: float = 0.05
    #: Weight of the KL term in the generator's loss (BCQ reference code and d3rlpy: 0.5).
    kl_weight: float = 0.5
    #: Prior latents are clipped to [−latent_clip, latent_clip] when decoding (BCQ paper: 0.5).
    latent_clip: float = 0.5

    def __post_init__(self):
        super().__post_init__()
        if self.n_action_samples < 1:
            raise ValueError(f"n_action_samples must be positive, got {self.n_action_samples}")
        if not 0.0 <= self.lam <= 1.0:
            raise ValueError(f"lam must be in [0, 1], got {self.lam}")
        if self.max_perturbation < 0.0:
            raise ValueError(f"max_perturbation must be non-negative, got {self.max_perturbation}")


class BCQ(Algorithm):
    name = "bcq"
    config_class = BCQConfig
    precisions = ("fp32", "bf16")
    #: Latent dimension: twice the action dimension (BCQ paper).
    latent_dim = 2

    def build(self) -> None:
        c, E, D, L = self.config, self.members, self.state_dim, self.latent_dim
        self.encoder = EnsembleMLP(E, D + 1, 2 * L, c.hidden)
        self.decoder = EnsembleMLP(E, D + L, 1, c.hidden)
        self.actor = EnsembleMLP(E, D + 1, 1, c.hidden)
        self.actor_target = EnsembleMLP(E, D + 1, 1, c.hidden)
        self.critic = EnsembleMLP(2 * E, D + 1, 1, c.hidden)  # member 2e + j: twin j of seed e
        self.critic_target = EnsembleMLP(2 * E, D + 1, 1, c.hidden)
        latents = []
        for e, seed in enumerate(c.seeds):
            self.actor.reset_member(e, torch.Generator().manual_seed(seed))
            self.encoder.reset_member(e, torch.Generator().manual_seed(3_000 + seed))
            self.decoder.reset_member(e, torch.Generator().manual_seed(4_000 + seed))
            for j in range(2):
                self.critic.reset_member(2 * e + j, torch.Generator().manual_seed(1_000 * (j + 1) + seed))
            # The fixed act-time latents: the prior's mode, then clipped prior draws (see the docstring).
            draws = torch.randn(c.n_action_samples - 1, L, generator=torch.Generator().manual_seed(70_000 + seed))
            latents.append(torch.cat([torch.zeros(1, L), draws.clamp(-c.latent_clip, c.latent_clip)]))
        self.act_latents = torch.stack(latents).to(self.device)  # (E, n, L)
        for target, net in ((self.actor_target, self.actor), (self.critic_target, self.critic)):
            target.load_state_dict(net.state_dict())
            target.requires_grad_(False)
        self.actor_opt = self.adam(self.actor.parameters(), "actor_lr")
        self.critic_opt = self.adam(self.critic.parameters(), "critic_lr")
        self.vae_opt = self.adam([*self.encoder.parameters(), *self.decoder.parameters()], "imitator_lr")

    def modules(self) -> dict[str, torch.nn.Module]:
        return {"encoder": self.encoder, "decoder": self.decoder, "actor": self.actor,
                "actor_target": self.actor_target, "critic": self.critic, "critic_target": self.critic_target}

    # -- networks ------------------------------------------------------------------------------
    def _decode(self, s: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """(E, B, D), (E, B, L) → (E, B, 1) actions in the bounds."""
        return squash(self.decoder(torch.cat([s, z], dim=-1)).float())

    def _prior(self, shape: tuple[int, ...]) -> torch.Tensor:
        """Clipped N(0, 1) latents (E, B, L), from each member's own seeded stream."""
        c = self.config
        return self.noise(torch.Size(shape)).clamp(-c.latent_clip, c.latent_clip)

    def _perturb(self, net: EnsembleMLP, s: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        """a + ξ(s, a), |ξ| ≤ Φ·H, clipped to the bounds: (E, B, 1)."""
        xi = self.config.max_perturbation * HALF_RANGE * torch.tanh(net(torch.cat([s, a], dim=-1)).float())
        return (a + xi).clamp(LOW, HIGH)

    def deterministic(self, s: torch.Tensor) -> torch.Tensor:
        E, B, _ = s.shape
        n = self.config.n_action_samples
        s_rep = s.repeat_interleave(n, dim=1)  # (E, B·n, D): state b at rows b·n … b·n + n − 1
        z = self.act_latents.repeat(1, B, 1)  # (E, B·n, L): z_k at row b·n + k
        cand = self._perturb(self.actor, s_rep, self._decode(s_rep, z))  # (E, B·n, 1)
        q1 = self.twin_q(self.critic, s_rep, cand)[:, 0].view(E, B, n)
        best = q1.argmax(dim=2, keepdim=True)  # (E, B, 1)
        return cand.view(E, B, n).gather(2, best)

    # -- training ------------------------------------------------------------------------------
    def update(self, s, a, r, s2, terminal) -> dict[str, float]:
        c, E = self.config, self.members
        B, L, n = s.shape[1], self.latent_dim, c.n_action_samples
        # Generator: reconstruct the dataset's actions, latent posterior pulled to the prior.
        with self.autocast():
            mu, log_std = self.encoder(torch.cat([s, a], dim=-1)).float().split(L, dim=-1)
        log_std = log_std.clamp(_LOG_STD_MIN, _LOG_STD_MAX)
        std = log_std.exp()
        z = mu + std * self.noise(mu.shape)
        with self.autocast():
            recon = ((self._decode(s, z) - a) ** 2).mean(dim=(1, 2))  # (E,)
        kl = (-0.5 * (1 + 2 * log_std - mu ** 2 - std ** 2)).mean(dim=(1, 2))
        vae_loss = (recon + c.kl_weight * kl).sum()
        self.vae_opt.zero_grad(set_to_none=True)
        vae_loss.backward()
        self.vae_opt.step()
        # Critics: soft clipped double-Q over n perturbed generator actions at s' (BCQ eq. 13).
        with torch.no_grad(), self.autocast():
            s2_rep = s2.repeat_interleave(n, dim=1)  # (E, B·n, D)
            a2 = self._perturb(self.actor_target, s2_rep, self._decode(s2_rep, self._prior((E, B * n, L))))
            q2 = self.twin_q(self.critic_target, s2_rep, a2)  # (E, 2, B·n)
            soft = c.lam * q2.min(dim=1).values + (1 - c.lam) * q2.max(dim=1).values  # (E, B·n)
            y = r + c.gamma * (1.0 - terminal) * soft.view(E, B, n).max(dim=2).values  # (E, B)
        with self.autocast():
            q = self.twin_q(self.critic, s, a)  # (E, 2, B)
        critic_loss = ((q - y.unsqueeze(1)) ** 2).mean(dim=2).sum()
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_opt.step()
        # Actor: perturb generator actions towards higher Q_1.
        with torch.no_grad(), self.autocast():
            sampled = self._decode(s, self._prior((E, B, L)))
        with self.autocast():
            # Q_1 alone: the first twin of each seed (members 0, 2, …), half the passes of both; its
            # weights frozen, as only ξ learns from this loss.
            q1 = self.critic.forward_every(torch.cat([s, self._perturb(self.actor, s, sampled)], dim=-1), 0, 2,
                                           frozen=True)
            actor_loss = -q1.float().squeeze(-1).mean(dim=1).sum()
        self.actor_opt.zero_grad(set_to_none=True)
        actor_loss.backward()
        self.actor_opt.step()
        self.polyak(((self.critic_target, self.critic), (self.actor_target, self.actor)), c.tau)
        return {"vae_loss": vae_loss.item() / E, "critic_loss": critic_loss.item() / E,
                "actor_loss": actor_loss.item() / E}
