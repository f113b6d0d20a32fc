"""E3 and E4's retraining as one ensemble, on real variant datasets of a real drop: each variant's
registered version acts as the lone run on its own dataset does, and carries its own lineage."""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path

import numpy as np
import polars as pl
import pytest
import torch

from models.algorithm import TORCH_THREADS
from models.registry import Registry
from pipelines.drops.dataset import build_dataset
from pipelines.drops.ingest import read_drop
from pipelines.drops.mdp import MdpConfig, build_transitions
from pipelines.learning.recipe import offline_variants, offline_version, variant_groups
from pipelines.paths import DataRoot
from pipelines.profiles import get_profile

PARAMS = {"hidden": (32, 32), "batch_size": 64, "actor_lr": 1e-3, "critic_lr": 1e-3}


@pytest.fixture(scope="module")
def variant_datasets(small_drop, small_dataset):
    """The full MDP (`small_dataset`) and four variants of it, built from the same drop."""
    drop = read_drop(small_drop)
    base = MdpConfig()
    configs = {"relvel_minus": base.variant("relvel_minus"), "spat_minus": base.variant("spat_minus"),
               "jerk_minus": base.variant("jerk_minus"),
               "efficiency_x2": dataclasses.replace(base, reward=dataclasses.replace(base.reward, w1=2.0))}
    return {"full": small_dataset,
            **{n: build_dataset({"small": build_transitions(drop.trajectories, drop.signal_timing, drop.meta,
                                                              c).transitions}, {"small": drop.sha256}, c, "smoke")
               for n, c in configs.items()}}


def test_each_variant_of_the_ensemble_is_its_lone_run_and_its_own_version(variant_datasets, tmp_path):
    root, profile = DataRoot(tmp_path / "home"), get_profile("smoke")
    cards = offline_variants(root, profile, variant_datasets, params=PARAMS, steps=30, seeds=(0, 1))
    registry = Registry(root)
    for name, ds in variant_datasets.items():
        card = cards[name]
        assert card["dataset_id"] == ds.dataset_id and card["state_features"] == ds.manifest["state_features"]
        [where] = card["training"]["ensembles"]  # ten members: one ensemble
        assert where["variants"] == list(variant_datasets) and where["seeds"] == [0, 1]
        assert where["members"] == 2 * len(variant_datasets)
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
    """Past `max_members` the members are split into ensembles (the CPU's caches), a variant's seeds
    over two where the cut falls inside it: each variant's version is the same as when all train as
    one ensemble, the split one joined from its two."""
    profile = get_profile("smoke")
    one = offline_variants(DataRoot(tmp_path / "one"), profile, variant_datasets, params=PARAMS, steps=20, seeds=(0, 1))
    split = offline_variants(DataRoot(tmp_path / "split"), profile, variant_datasets, params=PARAMS, steps=20,
                             seeds=(0, 1), max_members=4)
    names = list(variant_datasets)
    # Ten members cut as 4 + 3 + 3: the fourth variant's seeds 0 and 1 in the second and third.
    assert [[w["variants"] for w in split[n]["training"]["ensembles"]] for n in names] == \
        [[names[0:2]], [names[0:2]], [names[2:4]], [names[2:4], names[3:5]], [names[3:5]]]
    assert [[w["members"] for w in split[n]["training"]["ensembles"]] for n in names] == [[4], [4], [3], [3, 3], [3]]
    assert [w["seeds"] for w in split[names[3]]["training"]["ensembles"]] == [[0], [1]]
    assert split[names[3]]["seeds"] == [0, 1] and split[names[3]]["training_curve"][-1]["step"] == 20
    _assert_same_versions(variant_datasets, (tmp_path / "one", one), (tmp_path / "split", split), atol=1e-4)


def _assert_same_versions(variant_datasets, first, second, atol: float) -> None:
    """Each variant's version in (root, cards) `first` acts as its version in `second` does."""
    states = variant_datasets["full"].transitions[:300]
    for n in variant_datasets:
        a = Registry(DataRoot(first[0])).load(first[1][n]["version"])
        b = Registry(DataRoot(second[0])).load(second[1][n]["version"])
        x = states.select(a.features).to_numpy()
        np.testing.assert_allclose(a.act(x), b.act(x), atol=atol)


def test_variant_groups_are_near_equal_runs_of_members_at_least_one_per_worker():
    names, seeds = [f"v{i}" for i in range(16)], (0, 1, 2, 3, 4)
    e4 = variant_groups(names, seeds)  # E4: 16 cells x 5 seeds, at most 25 members: whole cells
    assert [[n for n, _ in g] for g in e4] == [names[0:4], names[4:8], names[8:12], names[12:16]]
    assert all(own == seeds for g in e4 for _, own in g)
    e3 = variant_groups(names[:5], seeds, workers=2)  # E3: one per core, 13 + 12
    assert e3 == [[("v0", seeds), ("v1", seeds), ("v2", (0, 1, 2))], [("v2", (3, 4)), ("v3", seeds), ("v4", seeds)]]
    assert variant_groups(names[:5], seeds, workers=1) == [[(n, seeds) for n in names[:5]]]
    assert variant_groups(names[:1], seeds, workers=2) == [[("v0", (0, 1, 2))], [("v0", (3, 4))]]
    # 15 cells x 5 seeds on two workers: four ensembles (two each), not three of 25 (two on one worker).
    e4_reused = variant_groups(names[:15], seeds, workers=2)
    assert [sum(len(own) for _, own in g) for g in e4_reused] == [19, 19, 19, 18]
    assert [sum(len(own) for _, own in g) for g in variant_groups(names, seeds, workers=2)] == [20, 20, 20, 20]
    members = [(n, s) for g in variant_groups(names, (0, 1, 2), 10, 2) for n, own in g for s in own]
    assert members == [(n, s) for n in names for s in (0, 1, 2)]  # every member once, in order


def test_ensembles_trained_in_worker_processes_are_the_ones_trained_here(variant_datasets, tmp_path):
    """Two workers, one torch thread each, against training in this process: the same versions."""
    profile = get_profile("smoke")
    here = offline_variants(DataRoot(tmp_path / "here"), profile, variant_datasets, params=PARAMS, steps=20,
                            seeds=(0, 1), workers=1, max_members=6)
    ends = []
    apart = offline_variants(DataRoot(tmp_path / "apart"), profile, variant_datasets, params=PARAMS, steps=20,
                             seeds=(0, 1), workers=2, max_members=6, progress=lambda k, n, rows: ends.append((k, n)))
    assert ends == [(1, 2), (2, 2)]
    names = list(variant_datasets)
    for cards in (here, apart):  # ten members as 5 + 5: the third variant's seeds 0 and 1 in the two
        assert [[w["variants"] for w in cards[n]["training"]["ensembles"]] for n in names] == \
            [[names[0:3]]] * 2 + [[names[0:3], names[2:5]]] + [[names[2:5]]] * 2
    pids = {n: {w["pid"] for w in apart[n]["training"]["ensembles"]} for n in names}
    assert len(set().union(*pids.values())) == 2 and len(pids[names[2]]) == 2  # two processes trained them
    assert {w["pid"] for n in names for w in here[n]["training"]["ensembles"]} == {os.getpid()}
    _assert_same_versions(variant_datasets, (tmp_path / "here", here), (tmp_path / "apart", apart), atol=1e-5)
    assert all(here[n]["training_curve"] == apart[n]["training_curve"] for n in names)


@pytest.mark.parametrize("parent", ["default", "sigterm_ignored"])
def test_a_failing_worker_names_its_ensemble_and_stops_the_others(variant_datasets, parent, request):
    """The error comes at once: the other worker's long job is stopped, not waited for — also in a
    parent that ignores SIGTERM, as Dagster leaves one (conftest `sigterm_ignored`)."""
    if parent != "default":
        request.getfixturevalue(parent)
    import multiprocessing as mp
    import time

    from pipelines.learning.ensemble_pool import EnsembleJob, train_ensembles
    from models.crr import CRRConfig
    from models.data import training_split

    data = training_split(variant_datasets["full"])
    long = EnsembleJob("crr", CRRConfig(seeds=(0,), hidden=(8,), batch_size=16), data.inputs, "fp32", 10 ** 6)
    bad = EnsembleJob("crr", CRRConfig(seeds=(0, 1), hidden=(8,), batch_size=16), data.inputs, "fp32", 2,
                      member_rewards=(0, 5))  # reward rows the data does not have
    before = set(mp.active_children())
    t0 = time.monotonic()
    with pytest.raises(RuntimeError, match=r"ensemble 2 of 2 \(crr, 2 members\) failed in its worker"):
        train_ensembles([(long, data), (bad, data)], workers=2)
    assert time.monotonic() - t0 < 120  # a million steps take far longer than this
    left = [c for c in mp.active_children() if c not in before]  # this pool's workers
    # Asked of the kernel: the executor's own thread may reap a worker first, and `is_alive()` then
    # wrongly says yes (its waitpid finds no child). A killed worker can take seconds to go on a
    # loaded host (one was still there after a 10 s join on CI): up to a minute, then its state.
    deadline = time.monotonic() + 60
    while (running := [c.pid for c in left if _running(c.pid)]) and time.monotonic() < deadline:
        for child in left:
            child.join(timeout=1)
    assert not running, {pid: _state(pid) for pid in running}


def _state(pid: int) -> str | None:
    """Process `pid`'s state letter (R, S, D, Z …) from Linux /proc, None when it is gone."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return None


def _running(pid: int) -> bool:
    """Whether process `pid` exists and is not a zombie."""
    return _state(pid) not in (None, "Z")


def test_a_variant_already_trained_to_its_spec_is_that_version_and_is_not_trained_again(variant_datasets, tmp_path):
    """E3's full model trained as the champion is (the paper profile, where the steps agree), E4's
    weight cell (1, 1) as E3's full model: the registry's version of that spec is taken, and only
    the others train."""
    root, profile = DataRoot(tmp_path / "home"), get_profile("smoke")
    full = variant_datasets["full"]
    _, champion = offline_version(root, profile, full, "crr", params=PARAMS, steps=20, epochs=1, eval_episodes=0,
                                  seeds=(0, 1), workers=1)
    assert champion["training_code"]
    lines, ends = [], []
    some = {n: variant_datasets[n] for n in ("full", "spat_minus", "efficiency_x2")}
    cards = offline_variants(root, profile, some, params=PARAMS, steps=20, seeds=(0, 1), log=lines.append,
                             progress=lambda k, n, rows: ends.append((k, n)))
    assert cards["full"]["version"] == champion["version"] and cards["full"]["reused"]
    assert not cards["spat_minus"].get("reused") and not cards["efficiency_x2"].get("reused")
    assert [w["variants"] for w in cards["spat_minus"]["training"]["ensembles"]] == [["spat_minus", "efficiency_x2"]]
    assert any(f"as {champion['version']}" in line and "not trained again" in line for line in lines)
    assert any("training 2 variant(s), 4 members" in line for line in lines)
    # Its steps as it trains, in VARIANT_PROGRESS_REPORTS chunks (the last one is `progress`'s).
    assert [line for line in lines if line.startswith("ensemble ")] == [
        f"ensemble 1 of 1 (4 members): {k:,} of 20 steps" for k in range(2, 20, 2)]
    # The same call again trains nothing: every version is already there.
    ends.clear()
    again = offline_variants(root, profile, some, params=PARAMS, steps=20, seeds=(0, 1),
                             progress=lambda k, n, rows: ends.append((k, n)))
    assert ends == [] and all(again[n]["reused"] for n in some)
    assert {n: c["version"] for n, c in again.items()} == {n: c["version"] for n, c in cards.items()}
    # Another spec (steps, seeds, hyperparameters, code) is trained.
    longer = offline_variants(root, profile, {"full": full}, params=PARAMS, steps=21, seeds=(0, 1))
    assert not longer["full"].get("reused") and longer["full"]["version"] != champion["version"]
    other_seeds = offline_variants(root, profile, {"full": full}, params=PARAMS, steps=20, seeds=(0, 2))
    assert not other_seeds["full"].get("reused")
    registry = Registry(root)
    spec = dict(dataset_id=full.dataset_id, dataset_content=full.manifest["content_hash"],
                hyperparameters=champion["hyperparameters"], steps=20, precision=champion["precision"],
                training_code=champion["training_code"])
    assert registry.find_trained("crr", **spec)["version"] == champion["version"]
    # Nor do the asking process's own torch threads: a fresh process (a Dagster step under the
    # multiprocess executor) has the cores' count until it builds an algorithm, and every training
    # runs with TORCH_THREADS, which the card records.
    assert champion["machine"]["threads"] == TORCH_THREADS
    before = torch.get_num_threads()
    torch.set_num_threads(TORCH_THREADS + 1)
    try:
        assert registry.find_trained("crr", **spec)["version"] == champion["version"]
    finally:
        torch.set_num_threads(before)
    assert registry.find_trained("crr", **{**spec, "training_code": "0" * 16}) is None
    assert registry.find_trained("crr", **{**spec, "precision": "fp64"}) is None
    # The same id, other rows (transitions rebuilt by other code from the same files): trained anew.
    assert registry.find_trained("crr", **{**spec, "dataset_content": "0" * 16}) is None
    assert registry.find_trained("crr", **{**spec, "dataset_content": None}) is None
    # Another kind of machine (another torch, another kernel width) would not give these weights.
    card_path = root.home / "registry" / "cards" / f"{champion['version']}.json"
    card = json.loads(card_path.read_text())
    card_path.write_text(json.dumps({**card, "machine": {**card["machine"], "torch": "0.0.0"}}))
    assert registry.find_trained("crr", **spec) is None
    # Nor another CPU generation under the same name and units (a Zen 4 card on a Zen 5), nor a
    # card from before the family was recorded.
    other = (card["machine"]["cpu_family"] or 0) + 1
    for machine in ({**card["machine"], "cpu_family": other},
                    {k: v for k, v in card["machine"].items() if k not in ("cpu_family", "cpu_model_number")}):
        card_path.write_text(json.dumps({**card, "machine": machine}))
        assert registry.find_trained("crr", **spec) is None
    card_path.write_text(json.dumps(card))
    # A checkpoint whose bytes are not the card's is not reused (it would be refused at loading).
    checkpoint = root.home / "registry" / card["checkpoint"]
    good = checkpoint.read_bytes()
    checkpoint.write_bytes(good[:-1] + bytes([good[-1] ^ 1]))
    assert registry.find_trained("crr", **spec) is None
    checkpoint.write_bytes(good)
    assert registry.find_trained("crr", **spec)["version"] == champion["version"]


def test_a_reused_full_model_still_gives_the_ablations_their_widest_tensors(variant_datasets, tmp_path):
    """With the full model reused, the ablations left to train hold none of each other's features:
    they are cut from the full dataset's tensors all the same."""
    root, profile = DataRoot(tmp_path / "home"), get_profile("smoke")
    some = {n: variant_datasets[n] for n in ("full", "relvel_minus", "spat_minus")}
    offline_version(root, profile, some["full"], "crr", params=PARAMS, steps=10, epochs=1, eval_episodes=0,
                    seeds=(0,), workers=1)
    cards = offline_variants(root, profile, some, params=PARAMS, steps=10, seeds=(0,))
    assert cards["full"]["reused"] and not cards["relvel_minus"].get("reused")
    assert cards["relvel_minus"]["state_features"] == some["relvel_minus"].manifest["state_features"]
