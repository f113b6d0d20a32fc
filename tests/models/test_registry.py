"""The model registry: versions with lineage, integrity on load, aliases behind the gate."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from models.bc import BC, BCConfig
from models.registry import Registry, RegistryError
from pipelines.paths import DataRoot
from tests.models.test_algorithms import FEATURES, INPUTS, bandit

#: Plain IDM's driving in the gate's runs, and a candidate that drives like it.
IDM = {"reached_line_share": 1.0, "travel_time_mean": 40.0, "near_miss_2s": 0.2, "near_miss_05s": 0.0, "collisions": 0}
DRIVES = {"reached_line_share": 0.99, "travel_time_mean": 42.0, "shield_share": 0.03}
MANIFEST = {"dataset_id": "ds123", "drops": {"d1": {"trajectories_csv": "ab" * 32}}, "mdp_config_hash": "h",
            "mdp_config": {"reward": {"w1": 1.0, "w2": 1.0, "w3": 1.0}}}


def _constant_policy(accel: float) -> BC:
    """A BC whose actor ignores its input and always asks for `accel` m/s²: +2.6 drives as IDM
    does (the safety law takes min(a, a_IDM)), 0 never accelerates again once it has braked."""
    from models.squash import unsquash

    m = BC(BCConfig(seeds=(0,), hidden=(16,), batch_size=32), INPUTS)
    last = m.actor.layers[-1]
    with torch.no_grad():
        last.weight.zero_()
        last.bias.fill_(float(unsquash(torch.tensor(accel))))
    return m


def _model(seed=0, steps=5):
    m = BC(BCConfig(seeds=(seed,), hidden=(16,), batch_size=32), INPUTS)
    return m, m.fit(bandit(n=500), steps=steps, log_every=1)


def test_register_list_load_and_lineage(tmp_path):
    reg = Registry(DataRoot(tmp_path))
    m, history = _model()
    card = reg.register(m, dataset_manifest=MANIFEST, history=history, profile="smoke")
    card2 = reg.register(_model(seed=1)[0], dataset_manifest=MANIFEST, history=[], profile="smoke")
    assert (card["version"], card2["version"]) == ("bc-v1", "bc-v2")
    assert [c["version"] for c in reg.list()] == ["bc-v1", "bc-v2"]
    assert card["dataset_id"] == "ds123" and card["drops"]["d1"]["trajectories_csv"] == "ab" * 32
    assert card["state_features"] == list(FEATURES) and card["seeds"] == [0] and len(card["training_curve"]) == 5
    assert card["reward"]["w1"] == 1.0 and card["code_version"] and card["format_version"] == 1
    assert card["precision"] == "fp32" and card["network_input"]["features"] == list(FEATURES)
    path = reg.checkpoint("bc-v1")
    assert path.name == f"{card['sha256']}.pt"
    states = np.random.default_rng(0).normal(size=(10, len(FEATURES)))
    np.testing.assert_array_equal(reg.load("bc-v1").act(states), m.act(states))
    with pytest.raises(RegistryError, match="known: \\['bc-v1', 'bc-v2'\\]"):
        reg.card("bc-v9")


def test_a_tampered_or_truncated_checkpoint_is_refused(tmp_path):
    reg = Registry(DataRoot(tmp_path))
    reg.register(_model()[0], dataset_manifest=MANIFEST, history=[], profile="smoke")
    path = reg.checkpoint("bc-v1")
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(RegistryError, match="corrupt or was changed"):
        reg.load("bc-v1")
    path.write_bytes(bytes(data[: len(data) // 3]))
    with pytest.raises(RegistryError, match="corrupt or was changed"):
        reg.checkpoint("bc-v1")


def test_the_gate_moves_the_champion_only_when_not_worse(tmp_path):
    reg = Registry(DataRoot(tmp_path))
    for seed in range(3):
        reg.register(_model(seed)[0], dataset_manifest=MANIFEST, history=[], profile="smoke")
    safe = {"near_miss_2s": 0.01, "near_miss_05s": 0.0, "collisions": 0, **DRIVES}
    assert reg.promote("bc-v1", "champion", safe, None, idm=IDM) == (True, "champion -> bc-v1")
    ok, why = reg.promote("bc-v2", "champion", {**safe, "collisions": 1}, safe, idm=IDM)
    assert not ok and "collision" in why and reg.aliases()["champion"] == "bc-v1"
    ok, why = reg.promote("bc-v2", "champion", safe, None, idm=IDM)
    assert not ok and "same run" in why
    ok, why = reg.promote("bc-v2", "champion", safe, safe, idm=None)
    assert not ok and "beside plain IDM" in why
    assert reg.promote("bc-v3", "champion", {**safe, "near_miss_2s": 0.005}, safe, idm=IDM)[0]
    assert reg.aliases()["champion"] == "bc-v3" and reg.card("champion")["version"] == "bc-v3"
    assert [c["aliases"] for c in reg.list()] == [[], [], ["champion"]]
    # A gate that evaluated bc-v2 against bc-v1, while the alias moved to bc-v3: compared with the
    # wrong holder, so refused (and the alias stays).
    ok, why = reg.promote("bc-v2", "champion", safe, safe, idm=IDM, evaluated_holder="bc-v1")
    assert not ok and "moved to bc-v3" in why and "against bc-v1" in why and reg.aliases()["champion"] == "bc-v3"
    ok, why = reg.promote("bc-v2", "champion", safe, None, idm=IDM, evaluated_holder=None)
    assert not ok and "against no holder" in why
    assert reg.promote("bc-v2", "champion", safe, safe, idm=IDM, evaluated_holder="bc-v3")[0]


def test_every_promotion_is_kept_in_the_history_with_its_metrics(tmp_path):
    reg = Registry(DataRoot(tmp_path))
    for seed in range(3):
        reg.register(_model(seed)[0], dataset_manifest=MANIFEST, history=[], profile="smoke")
    assert reg.promotions() == []
    safe = {"method": "bc-v1", "near_miss_2s": 0.01, "near_miss_05s": 0.0, "collisions": 0, "ttc_cv": float("nan"),
            **DRIVES}
    reg.promote("bc-v1", "champion", safe, None, idm=IDM)
    reg.promote("bc-v2", "champion", {**safe, "collisions": 2}, safe, idm=IDM)  # refused: not in the history
    reg.promote("bc-v3", "champion", {**safe, "near_miss_2s": 0.005}, safe, idm=IDM)
    reg.promote("bc-v2", "challenger", safe, None, idm=IDM)
    hist = reg.promotions()
    assert [(h["alias"], h["version"], h["previous"]) for h in hist] == [
        ("champion", "bc-v1", None), ("champion", "bc-v3", "bc-v1"), ("challenger", "bc-v2", None)]
    assert hist[0]["reason"] == "drives like IDM; no previous holder" and hist[0]["incumbent"] is None
    assert hist[0]["idm"]["travel_time_mean"] == 40.0
    assert hist[1]["candidate"]["near_miss_2s"] == 0.005 and hist[1]["incumbent"]["near_miss_2s"] == 0.01
    assert "bc-v1" in hist[1]["reason"] and hist[1]["utc"].endswith("+00:00")
    # Strict JSON on disk: a NaN metric is written as null.
    raw = (tmp_path / "registry" / "promotions.json").read_text()
    assert "NaN" not in raw and json.loads(raw)[0]["candidate"]["ttc_cv"] is None


def test_the_evaluation_curve_is_kept_in_the_card(tmp_path):
    reg = Registry(DataRoot(tmp_path))
    curve = [{"epoch": 0, "step": 5, "member": 0, "seed": 0, "return": -3.5, "ttc_mean": 12.0, "jerk_mean": 0.4}]
    card = reg.register(_model()[0], dataset_manifest=MANIFEST, history=[], profile="smoke", evaluation_curve=curve)
    assert reg.card(card["version"])["evaluation_curve"] == curve
    other = reg.register(_model(1)[0], dataset_manifest=MANIFEST, history=[], profile="smoke")
    assert reg.card(other["version"])["evaluation_curve"] is None


def test_registering_the_same_weights_again_gives_the_same_version(tmp_path):
    reg = Registry(DataRoot(tmp_path))
    model = _model(0)[0]
    first = reg.register(model, dataset_manifest=MANIFEST, history=[], profile="smoke")
    again = reg.register(model, dataset_manifest=MANIFEST, history=[], profile="smoke")
    assert again["version"] == first["version"] and len(reg.list()) == 1
    other = reg.register(model, dataset_manifest={**MANIFEST, "dataset_id": "another"}, history=[], profile="smoke")
    assert other["version"] != first["version"]  # other data: its own version, whatever the bytes


def test_a_version_with_collisions_never_gets_an_alias_and_holding_it_is_no_move(tmp_path):
    reg = Registry(DataRoot(tmp_path))
    for seed in range(2):
        reg.register(_model(seed)[0], dataset_manifest=MANIFEST, history=[], profile="smoke")
    safe = {"near_miss_2s": 0.0, "near_miss_05s": 0.0, "collisions": 0, **DRIVES}
    ok, why = reg.promote("bc-v1", "champion", {**safe, "collisions": 1}, None, idm=IDM)
    assert not ok and "collision" in why and reg.aliases() == {}
    assert reg.promote("bc-v2", "champion", safe, None, idm=IDM)[0]
    ok, why = reg.promote("bc-v2", "champion", safe, None, idm=IDM)
    assert ok and "already holds" in why and len(reg.promotions()) == 1


def test_a_policy_that_does_not_drive_gets_no_alias_whatever_its_safety(tmp_path):
    reg = Registry(DataRoot(tmp_path))
    reg.register(_model()[0], dataset_manifest=MANIFEST, history=[], profile="smoke")
    perfect_safety = {"near_miss_2s": None, "near_miss_05s": None, "collisions": 0}  # never closes on anyone
    ok, why = reg.promote("bc-v1", "champion", {**perfect_safety, "reached_line_share": 0.0, "travel_time_mean": 300.0},
                          None, idm=IDM)
    assert not ok and "does not drive" in why and "reached_line_share" in why and "travel time" in why
    creeps = {**perfect_safety, "reached_line_share": 0.99, "travel_time_mean": 1.6 * IDM["travel_time_mean"],
              "shield_share": 0.0}
    ok, why = reg.promote("bc-v1", "champion", creeps, None, idm=IDM)
    assert not ok and "travel time" in why and "reached" not in why
    short = {**perfect_safety, "reached_line_share": IDM["reached_line_share"] - 0.03, "travel_time_mean": 40.0,
             "shield_share": 0.0}
    assert not reg.promote("bc-v1", "champion", short, None, idm=IDM)[0]
    # drive-check's criteria (`pipelines.driving_criteria`): 1.3x IDM's zone time creeps (the gate
    # took up to 1.5x before), and under 95 % reached fails even where IDM reaches as few.
    ok, why = reg.promote("bc-v1", "champion", {**creeps, "travel_time_mean": 1.3 * IDM["travel_time_mean"]}, None,
                          idm=IDM)
    assert not ok and "exceeds 1.25× IDM's" in why
    few = {**perfect_safety, "reached_line_share": 0.94, "travel_time_mean": 40.0, "shield_share": 0.0}
    ok, why = reg.promote("bc-v1", "champion", few, None, idm={**IDM, "reached_line_share": 0.94})
    assert not ok and "below 0.95" in why and "below IDM's" not in why
    # Drives like IDM only because the safety law brakes for it: its TTC is the law's.
    floored = {**perfect_safety, **DRIVES, "shield_share": 0.7}
    ok, why = reg.promote("bc-v1", "champion", floored, None, idm=IDM)
    assert not ok and "safety law" in why and "reached" not in why and "travel time" not in why
    ok, why = reg.promote("bc-v1", "champion", {**floored, "shield_share": None}, None, idm=IDM)
    assert not ok and "safety law" in why  # a missing share fails
    assert reg.aliases() == {}
    assert reg.promote("bc-v1", "champion", {**perfect_safety, **DRIVES}, None, idm=IDM)[0]
