"""One contract over every algorithm, and problems whose best action is known."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from models.bc import BC, BCConfig
from models.bcq import BCQ, BCQConfig
from models.crr import CRR, CRRConfig
from models.data import TensorData
from models.inputs import NetworkInput
from models.td3 import TD3, TD3Config
from pipelines import features as F

FEATURES = tuple(F.STATE_NAMES)
D = len(FEATURES)
#: States already standardised: the bandits' inputs need no support, encoding or scaling.
INPUTS = NetworkInput.unguarded(FEATURES, np.zeros(D), np.ones(D))
SMALL = {"hidden": (32, 32), "batch_size": 64}
ALGORITHMS = [(CRR, CRRConfig(**SMALL)), (BC, BCConfig(**SMALL)), (BCQ, BCQConfig(**SMALL)),
              (TD3, TD3Config(**SMALL))]


def bandit(n: int = 4000, seed: int = 0, best: float = 1.0, terminal_share: float = 1.0) -> TensorData:
    """Reward −(a − best)² with actions uniform in the bounds; with every transition terminal, a
    one-step problem whose best action is `best`."""
    g = torch.Generator().manual_seed(seed)
    s = torch.randn(n, D, generator=g)
    a = torch.rand(n, 1, generator=g) * (F.ACTION_HIGH - F.ACTION_LOW) + F.ACTION_LOW
    r = -(a[:, 0] - best) ** 2
    terminal = (torch.rand(n, generator=g) < terminal_share).float()
    return TensorData(s, a, r, torch.randn(n, D, generator=g), terminal, INPUTS)


@pytest.mark.parametrize("cls,cfg", ALGORITHMS, ids=lambda x: getattr(x, "name", ""))
def test_contract_train_save_load_config_and_bounds(cls, cfg, tmp_path):
    algo = cls(dataclasses.replace(cfg, seeds=(0, 1)), INPUTS)
    history = algo.fit(bandit(), steps=20, log_every=10)
    assert history and algo.steps == 20
    states = np.random.default_rng(0).normal(size=(50, D)) * 100
    acts = algo.act(states)
    assert acts.shape == (2, 50)
    assert (acts >= F.ACTION_LOW).all() and (acts <= F.ACTION_HIGH).all()
    path = algo.save(tmp_path / "m.pt")
    back = cls.load(path)
    np.testing.assert_array_equal(back.act(states), acts)
    assert back.config == algo.config and back.steps == 20
    assert cls.config_class.from_dict(algo.config.as_dict()) == algo.config
    with pytest.raises(ValueError, match="unknown"):
        cls.config_class.from_dict({"learning_rate": 1.0})
    other = CRR if cls is BC else BC
    with pytest.raises(ValueError, match="holds a"):
        other.load(path)


@pytest.mark.parametrize("cls,cfg", ALGORITHMS, ids=lambda x: getattr(x, "name", ""))
def test_the_ensemble_equals_seeds_trained_alone(cls, cfg):
    data = bandit(seed=3)
    both = cls(dataclasses.replace(cfg, seeds=(4, 9)), INPUTS)
    both.fit(data, steps=15)
    states = np.random.default_rng(1).normal(size=(20, D))
    together = both.act(states)
    for k, seed in enumerate((4, 9)):
        alone = cls(dataclasses.replace(cfg, seeds=(seed,)), INPUTS)
        alone.fit(data, steps=15)
        np.testing.assert_allclose(alone.act(states, member=0), together[k], atol=1e-5)


def test_crr_finds_the_best_action_and_bc_the_average():
    data = bandit(best=1.0)
    crr = CRR(CRRConfig(**SMALL, actor_lr=1e-3, critic_lr=1e-3), INPUTS)
    crr.fit(data, steps=600)
    bc = BC(BCConfig(**SMALL, lr=1e-3), INPUTS)
    bc.fit(data, steps=600)
    states = np.random.default_rng(2).normal(size=(200, D))
    a_crr, a_bc = crr.act(states, member=0), bc.act(states, member=0)
    assert abs(a_crr.mean() - 1.0) < 0.3
    assert abs(a_bc.mean() - (F.ACTION_LOW + F.ACTION_HIGH) / 2) < 0.3  # imitation of uniform actions
    # On data that mixes good and bad actions, CRR's policy earns more than BC's.
    assert -((a_crr - 1.0) ** 2).mean() > -((a_bc - 1.0) ** 2).mean() + 1.0


# Per algorithm: a config, and for every field a changed value — or (fields the change needs,
# value) where a field applies only in another setting (CRR's tau only with soft updates).
DEAD_FIELD_CASES = [
    (CRR, CRRConfig(**SMALL, target_update_interval=3),
     {"actor_lr": 3e-3, "critic_lr": 3e-3, "gamma": 0.5, "beta": 2.0, "weight_cap": 1.01,
      "advantage_type": "binary", "n_action_samples": 1,
      # Soft with a τ that moves the targets within the 8 steps (with the default 0.001 the
      # difference from hard copies every 3 steps stays below fp32's resolution on AVX2 CPUs).
      "target_update_type": ({"tau": 0.5}, "soft"),
      "target_update_interval": 1, "tau": ({"target_update_type": "soft"}, 0.5), "seeds": (1,), "batch_size": 32,
      "hidden": (16, 16)}),
    (BCQ, BCQConfig(**SMALL),
     {"actor_lr": 3e-3, "critic_lr": 3e-3, "imitator_lr": 3e-3, "gamma": 0.5, "tau": 0.5, "lam": 0.0,
      "n_action_samples": 3, "max_perturbation": 0.5, "kl_weight": 2.0, "latent_clip": 2.0, "seeds": (1,),
      "batch_size": 32, "hidden": (16, 16)}),
    (TD3, TD3Config(**SMALL),
     {"actor_lr": 3e-3, "critic_lr": 3e-3, "gamma": 0.5, "tau": 0.5, "policy_noise": 1.0, "noise_clip": 0.01,
      "policy_delay": 1, "seeds": (1,), "batch_size": 32, "hidden": (16, 16)}),
]


@pytest.mark.parametrize("cls,base,changes", DEAD_FIELD_CASES, ids=["crr", "bcq", "td3"])
def test_every_field_changes_training(cls, base, changes):
    """No dead config field: changing any one (where it applies) changes the trained policy."""
    data = bandit(seed=5, terminal_share=0.5)  # bootstrapping, so that γ and the targets matter
    states = np.random.default_rng(3).normal(size=(30, D))

    def trained(cfg):
        algo = cls(cfg, INPUTS)
        algo.fit(data, steps=8)
        return algo.act(states, member=0)

    ref = trained(base)
    for field in dataclasses.fields(cls.config_class):
        if field.name == "device":
            continue
        change = changes[field.name]
        if isinstance(change, tuple) and len(change) == 2 and isinstance(change[0], dict):
            setting = dataclasses.replace(base, **change[0])
            a, b = trained(setting), trained(dataclasses.replace(setting, **{field.name: change[1]}))
        else:
            a, b = ref, trained(dataclasses.replace(base, **{field.name: change}))
        assert not np.array_equal(a, b), f"{field.name} has no effect"  # training is deterministic
