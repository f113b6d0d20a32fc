"""Trials as one ensemble: members with their own learning rates, γ and β train as lone runs with
those settings would, and members that leave (pruned trials) leave the others as they were."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from models.crr import CRR, CRRConfig
from models.data import TensorData, with_rewards
from models.inputs import NetworkInput
from models.optim import MemberAdam
from tests.models.test_algorithms import FEATURES, INPUTS, SMALL, D, bandit

SETTINGS = ({"actor_lr": 3e-4, "critic_lr": 1e-3, "gamma": 0.95, "beta": 0.3},
            {"actor_lr": 1e-5, "critic_lr": 2e-4, "gamma": 0.999, "beta": 1.7},
            {"actor_lr": 1e-3, "critic_lr": 1e-5, "gamma": 0.9, "beta": 0.5})
STATES = np.random.default_rng(7).normal(size=(25, D))


def test_member_adam_is_torch_adam_per_member():
    torch.manual_seed(0)
    w = torch.randn(3, 4, 5, requires_grad=True)
    ref = w.detach().clone().requires_grad_(True)
    lrs = torch.tensor([1e-3, 5e-2, 1e-4])
    ours = MemberAdam([w], lrs)
    theirs = [torch.optim.Adam([ref], lr=float(lr)) for lr in lrs]  # one lone run per member's rate
    for step in range(20):
        g = torch.randn(3, 4, 5, generator=torch.Generator().manual_seed(step))
        w.grad = g.clone()
        ours.step()
        for e, opt in enumerate(theirs):
            ref.grad = torch.zeros_like(ref)
            ref.grad[e] = g[e]
            saved = ref.detach().clone()
            opt.step()
            with torch.no_grad():  # only member e moves under its own optimizer
                keep = torch.ones(3, dtype=bool)
                keep[e] = False
                ref[keep] = saved[keep]
    np.testing.assert_allclose(w.detach().numpy(), ref.detach().numpy(), rtol=1e-5, atol=1e-7)


def _lone(seed: int, setting: dict) -> CRR:
    return CRR(CRRConfig(**SMALL, seeds=(seed,)), INPUTS, member_params=(setting,))


def test_each_member_with_its_own_settings_equals_its_lone_run():
    data = bandit(seed=11, terminal_share=0.5)  # bootstrapping, so that γ matters
    seeds = (3, 8, 21)
    ensemble = CRR(CRRConfig(**SMALL, seeds=seeds), INPUTS, member_params=SETTINGS)
    ensemble.fit(data, steps=25)
    together = ensemble.act(STATES)
    for k, (seed, setting) in enumerate(zip(seeds, SETTINGS)):
        alone = _lone(seed, setting)
        alone.fit(data, steps=25)
        np.testing.assert_allclose(alone.act(STATES, member=0), together[k], atol=1e-5)
    # The settings matter: the members differ from one another and from the config's defaults.
    default = CRR(CRRConfig(**SMALL, seeds=(3,)), INPUTS)
    default.fit(data, steps=25)
    assert not np.allclose(default.act(STATES, member=0), together[0], atol=1e-3)


def test_members_that_leave_leave_the_others_as_they_were():
    data = bandit(seed=12, terminal_share=0.5)
    seeds = (3, 8, 21)
    ensemble = CRR(CRRConfig(**SMALL, seeds=seeds), INPUTS, member_params=SETTINGS)
    ensemble.fit(data, steps=10)
    ensemble.keep_members([0, 2])  # the second trial was pruned
    assert ensemble.members == 2 and ensemble.config.seeds == (3, 21)
    ensemble.fit(data, steps=15)
    for k, i in enumerate((0, 2)):
        alone = _lone(seeds[i], SETTINGS[i])
        alone.fit(data, steps=25)
        np.testing.assert_allclose(alone.act(STATES, member=0), ensemble.act(STATES)[k], atol=1e-5)


def test_only_the_per_member_fields_and_one_setting_per_seed_are_accepted():
    with pytest.raises(ValueError, match="cannot set"):
        CRR(CRRConfig(**SMALL, seeds=(0,)), INPUTS, member_params=({"batch_size": 64},))
    with pytest.raises(ValueError, match="member settings"):
        CRR(CRRConfig(**SMALL, seeds=(0, 1)), INPUTS, member_params=(SETTINGS[0],))
    with pytest.raises(ValueError, match="member_params"):
        CRR(CRRConfig(**SMALL, seeds=(0, 1)), INPUTS).keep_members([0])


# -- variants: members that read fewer features or another reward --------------------------------
VARIANT_FEATURES = {"full": FEATURES, "relvel_minus": tuple(f for f in FEATURES if f not in ("dv", "da")),
                    "spat_minus": tuple(f for f in FEATURES if f not in ("t_cur", "t_next", "p_cur"))}


def _variant_data(data: TensorData, features: tuple[str, ...], reward: torch.Tensor) -> TensorData:
    """What a lone run of the variant trains on: only its features' columns, its reward."""
    inputs = INPUTS.subset(features)
    cols = INPUTS.rows_of(inputs)
    return TensorData(data.s[:, cols], data.a, reward, data.s2[:, cols], data.terminal, inputs)


def test_each_variant_member_equals_its_lone_run_on_its_own_features_and_reward():
    data = bandit(seed=13, terminal_share=0.5)
    rewards = [data.r, data.r + data.s[:, 0] - 0.5 * data.s[:, 6]]  # the second reads d and dv
    names, seeds = list(VARIANT_FEATURES), (4, 9)
    members = [(v, k, s) for v in names for k in range(len(rewards)) for s in seeds]
    fast = {**SMALL, "actor_lr": 1e-3, "critic_lr": 1e-3}  # so that 25 steps show the views' effect
    ensemble = CRR(CRRConfig(**fast, seeds=tuple(s for *_, s in members)), INPUTS,
                   member_inputs=tuple(INPUTS.subset(VARIANT_FEATURES[v]) for v, *_ in members),
                   member_rewards=tuple(k for _, k, _ in members))
    ensemble.fit(with_rewards(data, [r.numpy() for r in rewards]), steps=25, log_every=5)
    together = ensemble.act(STATES)
    for i in range(0, len(members), len(seeds)):
        v, k, _ = members[i]
        rows = list(range(i, i + len(seeds)))
        alone = CRR(CRRConfig(**fast, seeds=seeds), INPUTS.subset(VARIANT_FEATURES[v]))
        history = alone.fit(_variant_data(data, VARIANT_FEATURES[v], rewards[k]), steps=25, log_every=5)
        cols = INPUTS.rows_of(alone.inputs)
        np.testing.assert_allclose(alone.act(STATES[:, cols]), together[rows], atol=1e-5)
        # Its model of its own: the variant's features only, acting as the lone run, its own losses.
        own = ensemble.member_model(rows)
        assert own.features == VARIANT_FEATURES[v] and own.config.seeds == seeds
        np.testing.assert_allclose(own.act(STATES[:, cols]), alone.act(STATES[:, cols]), atol=1e-5)
        mine = own.history_of_members()
        assert [h["step"] for h in mine] == [h["step"] for h in history]
        np.testing.assert_allclose([h["critic_loss"] for h in mine], [h["critic_loss"] for h in history], rtol=1e-4)
    # The views matter: without its features or under another reward, a member acts otherwise.
    assert not np.allclose(together[0], together[2 * len(seeds)], atol=1e-3)
    assert not np.allclose(together[0], together[len(seeds)], atol=1e-3)


def test_views_are_checked():
    with pytest.raises(ValueError, match="not this encoding's restricted"):
        INPUTS.rows_of(NetworkInput.unguarded(("d", "v"), np.zeros(2), np.full(2, 2.0)))
    with pytest.raises(ValueError, match="rewards per member"):
        CRR(CRRConfig(**SMALL, seeds=(0,)), INPUTS, member_rewards=(0,)).fit(bandit(), steps=1)
    with pytest.raises(ValueError, match="differ in their settings or encodings"):
        CRR(CRRConfig(**SMALL, seeds=(0, 1)), INPUTS,
            member_inputs=(INPUTS, INPUTS.subset(("d", "v")))).member_model([0, 1])


def test_a_subset_of_a_fitted_encoding_is_the_encoding_fitted_on_those_features():
    rng = np.random.default_rng(3)
    states = rng.normal(size=(500, D)) * 5 + 10
    states[::3, FEATURES.index("dd")] = 1000.0  # no leader: the gap encoding's flag
    support = {f: [float(states[:, i].min()), float(states[:, i].max())] for i, f in enumerate(FEATURES)}
    full = NetworkInput.fit(FEATURES, states, support)
    for features in VARIANT_FEATURES.values():
        cols = [FEATURES.index(f) for f in features]
        alone = NetworkInput.fit(features, states[:, cols], support)
        assert full.subset(features).columns == alone.columns
        np.testing.assert_allclose(full.subset(features).mean, alone.mean, rtol=1e-12)
        rows = full.rows_of(alone)
        x = torch.as_tensor(states, dtype=torch.float32)
        np.testing.assert_allclose(full.encode(x)[:, rows].numpy(), alone.encode(x[:, cols]).numpy(), atol=1e-6)
