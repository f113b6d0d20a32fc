"""E3 and E4's retraining as one ensemble, on real variant datasets of a real drop: each variant's
registered version acts as the lone run on its own dataset does, and carries its own lineage."""

from __future__ import annotations

import dataclasses

import numpy as np
import polars as pl
import pytest

from models.registry import Registry
from pipelines.drops.dataset import build_dataset
from pipelines.drops.ingest import read_drop
from pipelines.drops.mdp import MdpConfig, build_transitions
from pipelines.learning.recipe import offline_variants, offline_version
from pipelines.paths import DataRoot
from pipelines.profiles import get_profile

PARAMS = {"hidden": (32, 32), "batch_size": 64, "actor_lr": 1e-3, "critic_lr": 1e-3}


@pytest.fixture(scope="module")
def variant_datasets(small_drop):
    drop = read_drop(small_drop)
    base = MdpConfig()
    configs = {"full": base, "relvel_minus": base.variant("relvel_minus"), "spat_minus": base.variant("spat_minus"),
               "jerk_minus": base.variant("jerk_minus"),
               "efficiency_x2": dataclasses.replace(base, reward=dataclasses.replace(base.reward, w1=2.0))}
    return {n: build_dataset({"small": build_transitions(drop.trajectories, drop.signal_timing, drop.meta, c).transitions},
                             {"small": drop.sha256}, c, "smoke") for n, c in configs.items()}


def test_each_variant_of_the_ensemble_is_its_lone_run_and_its_own_version(variant_datasets, tmp_path):
    root, profile = DataRoot(tmp_path / "home"), get_profile("smoke")
    cards = offline_variants(root, profile, variant_datasets, params=PARAMS, steps=30, seeds=(0, 1))
    registry = Registry(root)
    for name, ds in variant_datasets.items():
        card = cards[name]
        assert card["dataset_id"] == ds.dataset_id and card["state_features"] == ds.manifest["state_features"]
        assert card["training"]["ensemble"]["variants"] == list(variant_datasets)
        assert card["training"]["ensemble"]["members"] == 2 * len(variant_datasets)
        assert card["training_curve"] and card["training_curve"][-1]["step"] == 30
        together = registry.load(card["version"])
        alone, _ = offline_version(root, profile, ds, "crr", params=PARAMS, steps=30, epochs=1, eval_episodes=0,
                                   seeds=(0, 1), register=False)
        states = ds.transitions.select(ds.manifest["state_features"]).to_numpy()[:300]
        np.testing.assert_allclose(together.act(states), alone.model.act(states), atol=1e-4)
    # The variants are not one policy: the features and the reward each change what is learnt.
    rows = variant_datasets["full"].transitions[:300]
    full = registry.load(cards["full"]["version"])
    for other in ("efficiency_x2", "relvel_minus"):
        model = registry.load(cards[other]["version"])
        assert not np.allclose(full.act(rows.select(full.features).to_numpy()),
                               model.act(rows.select(model.features).to_numpy()), atol=1e-3)


def test_variants_whose_transitions_differ_are_refused(variant_datasets, tmp_path):
    fewer = variant_datasets["full"]
    fewer = dataclasses.replace(fewer, transitions=fewer.transitions.filter(pl.col("step") > 0))
    with pytest.raises(ValueError, match="training transitions are not"):
        offline_variants(DataRoot(tmp_path / "home"), get_profile("smoke"),
                         {"full": variant_datasets["spat_minus"], "odd": fewer}, params=PARAMS, steps=2, seeds=(0,))


def test_many_variants_train_as_several_ensembles_of_at_most_max_members(variant_datasets, tmp_path):
    """Past `max_members` the variants are split into ensembles of whole variants (the CPU's caches):
    each variant's version is the same as when all train as one ensemble."""
    profile = get_profile("smoke")
    one = offline_variants(DataRoot(tmp_path / "one"), profile, variant_datasets, params=PARAMS, steps=20, seeds=(0, 1))
    split = offline_variants(DataRoot(tmp_path / "split"), profile, variant_datasets, params=PARAMS, steps=20,
                             seeds=(0, 1), max_members=4)
    names = list(variant_datasets)
    assert [split[n]["training"]["ensemble"]["variants"] for n in names] == \
        [names[0:2], names[0:2], names[2:4], names[2:4], names[4:5]]
    assert [split[n]["training"]["ensemble"]["members"] for n in names] == [4, 4, 4, 4, 2]
    states = variant_datasets["full"].transitions[:300]
    for n in names:
        a = Registry(DataRoot(tmp_path / "one")).load(one[n]["version"])
        b = Registry(DataRoot(tmp_path / "split")).load(split[n]["version"])
        x = states.select(a.features).to_numpy()
        np.testing.assert_allclose(a.act(x), b.act(x), atol=1e-4)
