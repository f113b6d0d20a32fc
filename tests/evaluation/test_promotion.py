"""The promotion gate in SUMO: a registered policy is evaluated beside the alias's holder and
plain IDM in the same runs; one that does not drive, or that the safety law drives, never gets an
alias, whatever its TTC."""

from __future__ import annotations

import json

import numpy as np
from click.testing import CliRunner

from ilsg_cli.main import cli
from models.registry import Registry
from pipelines import features as F
from pipelines.evaluation.promotion import run_gate
from pipelines.paths import DataRoot
from pipelines.profiles import get_profile
from tests.models.test_registry import MANIFEST, _constant_policy


def test_the_models_cli_and_a_policy_that_drives_on_its_own_becomes_the_champion(tmp_path, monkeypatch,
                                                                                 small_dataset):
    from pipelines.learning.recipe import offline_version

    home = tmp_path / "home"
    monkeypatch.setenv("ILSG_HOME", str(home))
    reg = Registry(DataRoot(home))
    # BC on the synthetic drivers of a real (small) dataset: 1,000 steps and it drives as they do.
    offline_version(DataRoot(home), get_profile("smoke"), small_dataset, "bc", steps=1000, eval_episodes=0)
    listed = json.loads(CliRunner().invoke(cli, ["models", "list", "--json"]).output)
    assert [r["version"] for r in listed] == ["bc-v1"]
    shown = CliRunner().invoke(cli, ["models", "show", "bc-v1"])
    assert shown.exit_code == 0 and json.loads(shown.output)["dataset_id"] == small_dataset.dataset_id
    assert CliRunner().invoke(cli, ["models", "show", "nope"]).exit_code == 1
    res = CliRunner().invoke(cli, ["--profile", "smoke", "models", "promote", "bc-v1", "--seeds", "1"])
    assert res.exit_code == 0, res.output
    assert "promoted: champion -> bc-v1" in res.output and reg.aliases() == {"champion": "bc-v1"}
    from pipelines.simulation.controllers import make_controller

    ctrl = make_controller("policy:champion")
    acts = ctrl.act(np.zeros((3, len(F.STATE_NAMES))), ["a", "b", "c"])
    assert acts.shape == (3,) and (acts >= F.ACTION_LOW).all() and (acts <= F.ACTION_HIGH).all()


def _gate_a_constant_policy(tmp_path, monkeypatch, accel: float):
    """Register a policy that always asks for `accel` m/s² and run the gate on it (smoke, 1 seed)."""
    home = tmp_path / "home"
    monkeypatch.setenv("ILSG_HOME", str(home))
    reg = Registry(DataRoot(home))
    reg.register(_constant_policy(accel), dataset_manifest=MANIFEST, history=[], profile="smoke")
    gate = run_gate(DataRoot(home), get_profile("smoke"), "bc-v1", seeds=1)
    assert not gate.promoted and "does not drive" in gate.reason and reg.aliases() == {}
    return gate, {r["method"]: r for r in gate.summary.iter_rows(named=True)}


def test_the_gate_refuses_a_stalled_policy_in_sumo(tmp_path, monkeypatch):
    """A registered policy that never accelerates (a = 0: once stopped at a red it stays) has no
    conflict to speak of; the gate's runs beside plain IDM show its CAVs do not reach the line."""
    _, rows = _gate_a_constant_policy(tmp_path, monkeypatch, 0.0)
    assert rows["bc-v1"]["reached_line_share"] < 0.1 and rows["idm"]["reached_line_share"] > 0.9


def test_the_gate_refuses_a_policy_the_safety_law_drives(tmp_path, monkeypatch):
    """+2.6 m/s² all the time reaches the line as fast as IDM with IDM's TTC, because the law
    min(a, a_IDM) brakes for it at every queue and red: the law drove, not the policy."""
    gate, rows = _gate_a_constant_policy(tmp_path, monkeypatch, 2.59)
    assert "safety law" in gate.reason
    assert "reached" not in gate.reason and "travel time" not in gate.reason  # it does reach the line
    assert rows["bc-v1"]["shield_share"] > 0.1 and "shield_share" in gate.table()
