"""BCQ and TD3 (the paper's baselines): Table 3's settings, bandits whose best action is known,
and TD3's online loop in the real SUMO environment (their dead-field test is with CRR's in
test_algorithms.py; models.algorithm runs torch on one thread)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from models import ALGORITHM_NAMES, algorithm_class
from models.bc import BC, BCConfig
from models.bcq import BCQ, BCQConfig
from models.data import TensorData
from models.inputs import NetworkInput
from models.online import OnlineConfig, episode_seed, observation_box_input, train_online
from models.td3 import TD3, TD3Config
from pipelines import features as F
from pipelines.simulation.gym_env import SpeedGuidanceEnv
from tests.models.test_algorithms import INPUTS, SMALL, D, bandit

MIDDLE = (F.ACTION_LOW + F.ACTION_HIGH) / 2


def two_modes(n: int = 4000, seed: int = 0, good: float = 1.0, bad: float = -3.0) -> TensorData:
    """One-step problem, reward −(a − good)², where the data holds two behaviours: half the actions
    near `good`, half near `bad`, none in between."""
    g = torch.Generator().manual_seed(seed)
    s = torch.randn(n, D, generator=g)
    mode = torch.rand(n, 1, generator=g) < 0.5
    a = (torch.where(mode, good, bad) + 0.2 * torch.randn(n, 1, generator=g)).clamp(F.ACTION_LOW, F.ACTION_HIGH)
    return TensorData(s, a, -(a[:, 0] - good) ** 2, torch.randn(n, D, generator=g), torch.ones(n), INPUTS)


def test_both_are_registered_with_the_paper_table_3_defaults():
    assert {"bcq", "td3"} <= set(ALGORITHM_NAMES)
    assert algorithm_class("bcq") is BCQ and algorithm_class("td3") is TD3
    bcq, td3 = BCQConfig(), TD3Config()
    assert (bcq.actor_lr, bcq.critic_lr, bcq.imitator_lr, bcq.batch_size, bcq.gamma) == (1e-3, 1e-3, 1e-3, 256, 0.99)
    assert (td3.actor_lr, td3.critic_lr, td3.batch_size, td3.gamma, td3.tau) == (3e-4, 3e-4, 256, 0.99, 0.005)
    assert bcq.hidden == td3.hidden == (256, 256)


def test_bcq_acts_deterministically_and_within_its_perturbation_of_the_generator():
    data = two_modes(seed=1)
    algo = BCQ(BCQConfig(**SMALL, seeds=(0, 1), max_perturbation=0.0), INPUTS)
    algo.fit(data, steps=10)
    states = np.random.default_rng(0).normal(size=(40, D))
    np.testing.assert_array_equal(algo.act(states), algo.act(states))
    # With Φ = 0 every action is one of the generator's decodings at the fixed latents.
    x = torch.as_tensor(states, dtype=torch.float32)[None].expand(2, -1, -1)
    n = algo.config.n_action_samples
    with torch.no_grad():
        x_rep = x.repeat_interleave(n, dim=1)
        decoded = algo._decode(x_rep, algo.act_latents.repeat(1, 40, 1)).view(2, 40, n)
    assert (decoded == torch.as_tensor(algo.act(states))[..., None]).any(dim=2).all()


def test_bcq_picks_the_better_behaviour_where_bc_averages_them():
    data = two_modes(good=1.0, bad=-3.0)
    bcq = BCQ(BCQConfig(**SMALL), INPUTS)
    bcq.fit(data, steps=1000)
    bc = BC(BCConfig(**SMALL, lr=1e-3), INPUTS)
    bc.fit(data, steps=300)
    states = np.random.default_rng(2).normal(size=(200, D))
    a_bcq, a_bc = bcq.act(states, member=0), bc.act(states, member=0)
    assert abs(a_bcq.mean() - 1.0) < 0.3
    assert abs(a_bc.mean() - (-1.0)) < 0.5  # the average of the two behaviours, which no one did
    assert -((a_bcq - 1.0) ** 2).mean() > -((a_bc - 1.0) ** 2).mean() + 2.0


def test_td3_offline_finds_the_best_action():
    data = bandit(best=1.0)  # uniform actions over the bounds, reward −(a − 1)²
    td3 = TD3(TD3Config(**SMALL, actor_lr=1e-3, critic_lr=1e-3), INPUTS)
    history = td3.fit(data, steps=2000, log_every=500)
    assert all(np.isfinite(h["actor_loss"]) for h in history[1:])  # the actor learns from step 2 (delay 2)
    a = td3.act(np.random.default_rng(2).normal(size=(200, D)), member=0)
    assert abs(a.mean() - 1.0) < 0.4
    assert -((a - 1.0) ** 2).mean() > -((MIDDLE - 1.0) ** 2) + 2.0  # far better than imitating the data


# -- TD3 online, in the real environment --------------------------------------------------------
ONLINE_FEATURES = ("d", "v", "t_cur", "t_next", "p_cur", "dd")  # a subset, to exercise the mapping


def _online_run(env, inputs):
    model = TD3(TD3Config(hidden=(32, 32), batch_size=32, seeds=(0, 1)), inputs)
    history = train_online(model, env, steps=150, start_steps=50, exploration_noise=0.1, log_every=20)
    return model, history


def test_td3_trains_online_in_sumo_deterministically_per_seed(session_root):
    # A wide support (nothing clipped) and a scale of its own per feature, dd read raw.
    n = len(ONLINE_FEATURES)
    inputs = NetworkInput(ONLINE_FEATURES, (-1e4,) * n, (1e4,) * n, None, tuple(10.0 * i for i in range(n)),
                          tuple(1.0 + i for i in range(n)))
    env = SpeedGuidanceEnv(home=str(session_root.home), max_steps=60)
    try:
        model, history = _online_run(env, inputs)
        # The first observation of member 1's first episode, as the env gives it.
        first_obs, _ = env.reset(seed=episode_seed(1, 0))
    finally:
        env.close()
    # Again, from a factory the loop opens and closes (libsumo: one simulation at a time).
    again, history2 = _online_run(lambda: SpeedGuidanceEnv(home=str(session_root.home), max_steps=60), inputs)
    # Buffers fill: 150 transitions each; one gradient step per member step past the 50 random ones.
    assert history.buffer_sizes == [150, 150] and model.steps == 100
    assert [e["member"] for e in history.episodes][:4] == [0, 1, 0, 1]  # episodes alternate
    assert sum(e["length"] for e in history.episodes if e["member"] == 1) == 150
    # Uniform random commands up to +2.6 m/s² meet the law's bound: each episode says how much it cut.
    assert all(e["shield_cut"] >= 0 for e in history.episodes) and sum(e["shield_cut"] for e in history.episodes) > 0
    buf = history.buffers
    assert torch.isfinite(buf.s).all() and torch.isfinite(buf.r).all()
    assert ((buf.a >= F.ACTION_LOW) & (buf.a <= F.ACTION_HIGH)).all()
    for e, seed in enumerate((0, 1)):  # the first 50 actions are uniform, from the member's own stream
        rng = np.random.default_rng([60_000, seed])
        np.testing.assert_allclose(buf.a[e, :50, 0].numpy(), [rng.uniform(F.ACTION_LOW, F.ACTION_HIGH)
                                                              for _ in range(50)], rtol=1e-6)
    # States are the model's feature columns of the raw observation, encoded by its network input.
    cols = [F.STATE_NAMES.index(f) for f in ONLINE_FEATURES]
    mean, std = np.array(inputs.mean), np.array(inputs.std)
    np.testing.assert_allclose(buf.s[1, 0].numpy() * std + mean, first_obs[cols], rtol=1e-5, atol=1e-4)
    # Deterministic per seed: the same experience, losses and policy.
    assert history.episodes == history2.episodes
    np.testing.assert_equal(history.updates, history2.updates)  # NaN actor loss before the first delayed step
    states = np.array([[120.0, 8.0, 10.0, 0.0, 1.0, 1000.0], [40.0, 12.0, 3.0, 50.0, 0.0, 15.0]], dtype=np.float32)
    acts = model.act(states)
    np.testing.assert_array_equal(acts, again.act(states))
    assert acts.shape == (2, 2) and ((acts >= F.ACTION_LOW) & (acts <= F.ACTION_HIGH)).all()


def test_online_loop_sizes_and_inputs_are_checked():
    assert set(OnlineConfig().as_dict()) == {"steps", "start_steps", "exploration_noise", "log_every"}
    box = observation_box_input(ONLINE_FEATURES)  # the observation box when no dataset is given
    assert all(s > 0 for s in box.std) and box.support["d"][0] < 0 < box.support["d"][1]
    with pytest.raises(ValueError, match="not state features"):
        observation_box_input(("d", "speed"))
    model = TD3(TD3Config(**SMALL), box)
    with pytest.raises(ValueError, match="steps"):
        train_online(model, lambda: None, steps=0, start_steps=0, exploration_noise=0.1)
