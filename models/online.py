"""Online training in the SUMO environment (the paper's TD3 baseline): each ensemble member
collects its own experience in `pipelines.simulation.gym_env.SpeedGuidanceEnv` and learns from it.

The loop follows the TD3 reference code (Fujimoto et al. 2018): uniform random actions for a
member's first `start_steps` environment steps, then its deterministic action plus Gaussian noise
N(0, (exploration_noise · H)²), H the action half range, clipped to the bounds; after each of its
steps past `start_steps`, one gradient step on a batch from its own replay buffer.

The stored action is the commanded one and the reward the environment's. Every command at or
above the safety law's bound moves the vehicle alike, so a member can floor it and let the law
brake (each episode's `shield_cut`, the m/s² the law took off its commands, shows how much).

How the ensemble shares one environment (libsumo holds one simulation per process):
- members take turns by episode — member 0's episode, member 1's, … — each until it has its
  `steps` environment steps (its last episode is cut there and not stored as terminal or truncated);
- episode k of member e resets the environment with a seed drawn from (member seed, k), so the
  traffic a member meets, its random actions and its exploration noise follow its own seed;
- the gradient steps are one batched `model.update` over all members: the first once every member
  holds max(start_steps + 1, batch_size) transitions, then one more each time the slowest member
  adds one. Every member so makes one gradient step per own environment step (TD3's ratio) and the
  ones ahead wait for the slowest. A member trained in an ensemble is therefore not bit-identical
  to it trained alone (its updates come at other points of its episodes), but the whole run is
  deterministic for the given seeds (the test runs it twice).
Replay buffers hold every transition of the run (capacity `steps`; TD3's 10⁶ buffer never fills
either), on the model's device, states normalised with the model's mean and std. The stored
action is the one commanded (policy plus noise); the environment's safety shield may execute a
milder one, which is part of the dynamics the critic learns, as in any TD3 environment.

Observations: the environment observes every feature of `pipelines.features.STATE_NAMES`; the
model sees its `features` columns of the raw observation, encoded by its `NetworkInput` (guarded,
the leader gap encoded, standardised: `models.inputs`), as `pipelines.evaluation.training_episodes` does. An online model
has no dataset of its own: given the MDP dataset it takes that dataset's encoding (it then reads
states on the same scale, within the same support, as the offline ones it is compared with), else
`observation_box_input`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass, field

import numpy as np
import torch

from models.inputs import NetworkInput
from models.squash import HALF_RANGE
from pipelines import features as F


@dataclass(frozen=True)
class OnlineConfig:
    """The online loop's sizes, passed to `train_online` as keyword arguments (`as_dict()`)."""

    #: Environment steps per ensemble member (TD3 paper: 10⁶ on MuJoCo; size it from the run profile).
    steps: int = 100_000
    #: A member's first environment steps with uniform random actions, before any gradient step
    #: (TD3 paper §6.1: 10⁴ on the longer tasks, 10³ on the others).
    start_steps: int = 10_000
    #: Exploration noise std as a fraction of the action half range (TD3: 0.1 on actions in [−1, 1]).
    exploration_noise: float = 0.1
    #: Gradient steps between logged losses.
    log_every: int = 1_000

    def as_dict(self) -> dict:
        return asdict(self)


@dataclass
class OnlineHistory:
    #: Losses every `log_every` gradient steps (and the first): {step, **update logs}.
    updates: list[dict] = field(default_factory=list)
    #: Per finished (or cut) episode: {member, seed, episode, return, shield_cut (m/s² the safety
    #: law took off its commands, summed), length, env_steps, terminated}.
    episodes: list[dict] = field(default_factory=list)
    #: Transitions in each member's replay buffer at the end.
    buffer_sizes: list[int] = field(default_factory=list)
    #: The replay buffers themselves, for inspection (drop the history to free their memory).
    buffers: "ReplayBuffers | None" = None


def observation_box_input(features: tuple[str, ...]) -> NetworkInput:
    """An online model's input without a dataset: the environment's observation box as its support,
    standardised by the box's midpoint and half width. With a dataset, use its own encoding
    (`models.data.network_input`) so the online model reads states as the offline ones do."""
    unknown = [f for f in features if f not in F.STATE_NAMES]
    if unknown:
        raise ValueError(f"feature(s) {unknown} are not state features; known: {F.STATE_NAMES}")
    cols = [F.STATE_NAMES.index(f) for f in features]
    low, high = np.asarray(F.OBSERVATION_LOW)[cols], np.asarray(F.OBSERVATION_HIGH)[cols]
    return NetworkInput(tuple(features), tuple(low.tolist()), tuple(high.tolist()), None,
                        tuple(((low + high) / 2).tolist()), tuple(((high - low) / 2).tolist()))


class ReplayBuffers:
    """One replay buffer per ensemble member, as tensors (E, capacity, ·) on the device."""

    def __init__(self, members: int, capacity: int, state_dim: int, seeds: tuple[int, ...], device):
        self.capacity, self.device = capacity, device
        self.s = torch.zeros(members, capacity, state_dim, device=device)
        self.a = torch.zeros(members, capacity, 1, device=device)
        self.r = torch.zeros(members, capacity, device=device)
        self.s2 = torch.zeros(members, capacity, state_dim, device=device)
        self.terminal = torch.zeros(members, capacity, device=device)
        self.sizes = [0] * members
        # Batches like `models.data.Sampler`'s: one index stream per member, seeded like a lone run.
        self._generators = [torch.Generator().manual_seed(10_000 + s) for s in seeds]
        self._rows = torch.arange(members, device=device)[:, None]

    def add(self, e: int, s: torch.Tensor, a: float, r: float, s2: torch.Tensor, terminal: bool) -> None:
        i = self.sizes[e]
        if i >= self.capacity:
            raise ValueError(f"member {e}'s replay buffer is full ({self.capacity} transitions)")
        self.s[e, i], self.a[e, i, 0], self.r[e, i], self.s2[e, i] = s, a, r, s2
        self.terminal[e, i] = float(terminal)
        self.sizes[e] = i + 1

    def sample(self, batch_size: int):
        """(s, a, r, s2, terminal) with shapes (E, B, ·), each member from its own buffer."""
        idx = torch.stack([torch.randint(n, (batch_size,), generator=g)
                           for n, g in zip(self.sizes, self._generators)]).to(self.device)
        rows = self._rows
        return self.s[rows, idx], self.a[rows, idx], self.r[rows, idx], self.s2[rows, idx], self.terminal[rows, idx]


def episode_seed(member_seed: int, episode: int) -> int:
    """The environment seed of a member's episode: independent streams per (seed, episode)."""
    return int(np.random.SeedSequence([member_seed, episode]).generate_state(1)[0])


def train_online(model, env, steps: int, start_steps: int, exploration_noise: float,
                 callback: Callable[[int, dict], None] | None = None, log_every: int = 1_000) -> OnlineHistory:
    """Train `model` (any `Algorithm`, TD3 in the paper) online for `steps` environment steps per
    member; `env` is a `SpeedGuidanceEnv` (left open) or a function making one (closed at the end)."""
    if steps < 1 or start_steps < 0 or exploration_noise < 0:
        raise ValueError(f"need steps ≥ 1, start_steps ≥ 0, exploration_noise ≥ 0; got {steps}, "
                         f"{start_steps}, {exploration_noise}")
    owned = not hasattr(env, "step")  # a factory: this loop opens and closes the environment
    env = env() if owned else env
    if env.observation_space.shape != (len(F.STATE_NAMES),):
        raise ValueError(f"the environment observes {env.observation_space.shape}, not the "
                         f"{len(F.STATE_NAMES)} state features {F.STATE_NAMES}")
    unknown = [f for f in model.features if f not in F.STATE_NAMES]
    if unknown:
        raise ValueError(f"the model's feature(s) {unknown} are not observed; the environment has {F.STATE_NAMES}")
    cols = [F.STATE_NAMES.index(f) for f in model.features]  # observation → the model's raw state
    seeds, E, batch = model.config.seeds, model.members, model.config.batch_size
    buffers = ReplayBuffers(E, steps, model.state_dim, seeds, model.device)
    # Each member's random and exploration actions from its own stream.
    rngs = [np.random.default_rng([60_000, s]) for s in seeds]
    first = max(start_steps + 1, batch)  # a member's transitions before its first gradient step
    history, episodes, updates = OnlineHistory(), [0] * E, 0

    def normalised(raw: np.ndarray) -> torch.Tensor:
        return model.inputs.encode(torch.as_tensor(raw, device=model.device))

    def run_episode(e: int) -> None:
        nonlocal updates
        obs, _ = env.reset(seed=episode_seed(seeds[e], episodes[e]))
        state = obs[cols].astype(np.float32)
        total, cut, length, done, terminated = 0.0, 0.0, 0, False, False
        while not done and buffers.sizes[e] < steps:
            if buffers.sizes[e] < start_steps:
                a = rngs[e].uniform(F.ACTION_LOW, F.ACTION_HIGH)
            else:
                a = float(model.act(state[None, :], member=e)[0])
                a = float(F.clip_action(a + rngs[e].normal(0.0, exploration_noise * HALF_RANGE)))
            obs, r, terminated, truncated, info = env.step(np.array([a], dtype=np.float32))
            state2 = obs[cols].astype(np.float32)
            buffers.add(e, normalised(state), a, float(r), normalised(state2), terminated)
            total, cut, length = total + float(r), cut + float(info.get("shield_cut", 0.0)), length + 1
            state = state2
            done = terminated or truncated
            # One batched gradient step per transition of the slowest member past `first`.
            while updates < min(buffers.sizes) - first + 1:
                model.steps += 1
                updates += 1
                logs = model.update(*buffers.sample(batch))
                if model.steps % log_every == 0 or updates == 1:
                    history.updates.append({"step": model.steps, **logs})
                    if callback:
                        callback(model.steps, logs)
        history.episodes.append({"member": e, "seed": seeds[e], "episode": episodes[e], "return": total,
                                 "shield_cut": cut, "length": length, "env_steps": buffers.sizes[e],
                                 "terminated": bool(terminated)})
        episodes[e] += 1

    try:
        e = 0
        while min(buffers.sizes) < steps:
            if buffers.sizes[e] < steps:
                run_episode(e)
            e = (e + 1) % E
    finally:
        if owned:
            env.close()
    history.buffer_sizes, history.buffers = list(buffers.sizes), buffers
    return history
