"""A final training split over worker processes by seeds, on a real dataset with real SUMO curve
episodes: the joined ensemble is the version one process makes, with the same curve."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from models.bcq import BCQ
from models.crr import CRR, CRRConfig
from models.data import training_split
from pipelines.learning.recipe import offline_version, seed_parts
from pipelines.paths import DataRoot
from pipelines.profiles import get_profile

PARAMS = {"hidden": (32, 32), "batch_size": 64}


def test_seed_parts_are_near_equal_runs_in_order():
    assert seed_parts((0, 1, 2, 3, 4), 2) == [(0, 1, 2), (3, 4)]
    assert seed_parts((0, 1), 2) == [(0,), (1,)]
    assert seed_parts((7,), 2) == [(7,)]
    assert seed_parts((0, 1, 2), 1) == [(0, 1, 2)]


@pytest.mark.parametrize("algo", ["crr", "bcq"])
def test_seeds_trained_in_two_worker_processes_are_the_version_one_process_trains(small_dataset, tmp_path, algo):
    profile = get_profile("smoke")
    kw = dict(params=PARAMS, steps=40, epochs=2, eval_episodes=1, seeds=(0, 1, 2))
    _, here = offline_version(DataRoot(tmp_path / "here"), profile, small_dataset, algo, workers=1, **kw)
    epochs = []
    _, apart = offline_version(DataRoot(tmp_path / "apart"), profile, small_dataset, algo, workers=2,
                               progress=lambda e, n, rows: epochs.append((e, n, [r["member"] for r in rows])), **kw)
    assert epochs == [(1, 2, [0, 1, 2]), (2, 2, [0, 1, 2])]  # each epoch once, when every part has it
    assert here.get("training") is None
    parts = apart["training"]["parts"]
    assert [p["seeds"] for p in parts] == [[0, 1], [2]] and len({p["pid"] for p in parts}) == 2
    assert apart["hyperparameters"] == here["hyperparameters"] and apart["seeds"] == here["seeds"]
    from models.registry import Registry

    a, b = Registry(DataRoot(tmp_path / "here")).load(here["version"]), Registry(DataRoot(tmp_path / "apart")).load(apart["version"])
    states = small_dataset.transitions.select(a.features).to_numpy()[:300]
    np.testing.assert_allclose(a.act(states), b.act(states), atol=1e-5)
    key = [(r["epoch"], r["member"], r["seed"], r["step"]) for r in here["evaluation_curve"]]
    assert [(r["epoch"], r["member"], r["seed"], r["step"]) for r in apart["evaluation_curve"]] == key
    for r, s in zip(here["evaluation_curve"], apart["evaluation_curve"]):
        assert s["return"] == pytest.approx(r["return"], rel=1e-4, abs=1e-3)
        assert s["reached_share"] == r["reached_share"]
    assert [h["step"] for h in apart["training_curve"]] == [h["step"] for h in here["training_curve"]]
    for h, g in zip(here["training_curve"], apart["training_curve"]):
        for k in h:
            assert g[k] == pytest.approx(h[k], rel=1e-4, abs=1e-6), k


def test_only_ensembles_that_differ_in_their_seeds_join(small_dataset):
    data = training_split(small_dataset)
    one = CRR(CRRConfig(seeds=(0,), hidden=(8,)), data.inputs)
    other = CRR(CRRConfig(seeds=(1,), hidden=(8,)), data.inputs)
    joined = CRR.join_members([one, other])
    assert joined.config.seeds == (0, 1)
    states = small_dataset.transitions.select(one.features).to_numpy()[:50]
    np.testing.assert_allclose(joined.act(states)[1], other.act(states, member=0), atol=1e-6)
    wider = CRR(dataclasses.replace(CRRConfig(seeds=(1,), hidden=(8,)), beta=2.0), data.inputs)
    with pytest.raises(ValueError, match="differ in their seeds alone"):
        CRR.join_members([one, wider])
    with pytest.raises(ValueError, match="only crr ensembles"):
        CRR.join_members([one, BCQ(BCQ.config_class(seeds=(1,), hidden=(8,)), data.inputs)])


def test_the_pool_benchmark_times_both_sides_in_one_run():
    from pipelines.learning.benchmark import bench_pool

    res = bench_pool(ensembles=2, members=2, steps=5, transitions=2_000, batch_size=32, hidden=(16,))
    assert res["one_process"]["processes"] == 1 and res["in_workers"]["processes"] == 2
    assert len(res["in_workers"]["fit_s"]) == 2 and res["ratio"] > 0 and res["fit_ratio"] > 0
    assert res["one_process"]["seed_steps_per_s"] > 0 and res["in_workers"]["seed_steps_per_s"] > 0


def test_td3_seeds_trained_online_in_two_worker_processes_are_its_parts_joined(small_dataset, tmp_path):
    """Online, a member's updates wait for its ensemble's slowest member, so the split is not the
    one-process model; it is its parts, each trained as an ensemble of its own, joined."""
    from models.td3 import TD3
    from pipelines.learning.recipe import online_version

    profile = get_profile("smoke")  # 30 random steps first
    kw = dict(steps=70, eval_episodes=1, params={"hidden": (32, 32), "batch_size": 16})
    _, apart = online_version(DataRoot(tmp_path / "apart"), profile, small_dataset, seeds=(0, 1, 2), workers=2, **kw)
    parts = apart["training"]["parts"]
    assert [p["seeds"] for p in parts] == [[0, 1], [2]] and len({p["pid"] for p in parts}) == 2
    runs = [online_version(DataRoot(tmp_path / "here"), profile, small_dataset, seeds=seeds, workers=1, register=False, **kw)[0]
            for seeds in ((0, 1), (2,))]
    from models.registry import Registry

    joined, b = TD3.join_members([r.model for r in runs]), Registry(DataRoot(tmp_path / "apart")).load(apart["version"])
    assert joined.steps == b.steps == 70 - 30  # one gradient step per own step past the random ones
    states = small_dataset.transitions.select(b.features).to_numpy()[:300]
    np.testing.assert_allclose(joined.act(states), b.act(states), atol=1e-5)
    episodes = [(e["member"] + (2 if k else 0), e["episode"], e["env_steps"]) for k, r in enumerate(runs)
                for e in r.online_episodes]
    assert [(e["member"], e["episode"], e["env_steps"]) for e in apart["evaluation"]["online_episodes"]] == episodes
    assert [r["member"] for r in apart["evaluation_curve"]] == [0, 1, 2]
    assert apart["evaluation"]["online_config"]["steps"] == 70
