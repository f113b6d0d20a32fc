"""SUMO evaluation runs for real on the site: the safety law, the baselines, determinism."""

from __future__ import annotations

import numpy as np
import polars as pl
import pytest

from pipelines import features as F
from pipelines.simulation.controllers import make_controller
from pipelines.simulation.controllers.mpc import MpcController
from pipelines.evaluation.runs import EpisodeSpec, evaluate
from pipelines.simulation.scenario import IDM_PARAMS, ScenarioConfig
from pipelines.simulation.harness import run_episode

SCN = ScenarioConfig(volume="medium", mpr=1.0, seed=3, duration_s=240.0, warmup_s=30.0)


@pytest.fixture(scope="module")
def episodes(site, session_root):
    return {m: run_episode(site, SCN, make_controller(m), root=session_root)
            for m in ("idm", "glosa", "mpc", "constant:2.6")}


def _crossed_on_red(steps: pl.DataFrame) -> int:
    """CAVs whose last step on the approach, right before the stop line, was in red (not counting
    those still waiting there when the episode ends)."""
    end = steps["t_s"].max()
    last = steps.filter("is_cav").sort("t_s").group_by("veh_id").agg(pl.all().last())
    return last.filter((pl.col("d") < 7.5) & (pl.col("phase") == "R") & (pl.col("t_s") < end)).height


def test_the_safety_law_keeps_speeds_and_accelerations_in_bounds(episodes):
    for method in ("mpc", "constant:2.6"):
        cav = episodes[method].steps.filter("is_cav")
        assert cav.height > 100
        assert cav["v"].min() >= 0 and cav["v"].max() <= IDM_PARAMS["maxSpeed"] + 1e-6
        assert cav["a"].max() <= F.ACTION_HIGH + 1e-6


def test_the_idm_shield_prevents_collisions_under_an_adversarial_controller(episodes):
    ep = episodes["constant:2.6"]
    assert ep.decisions > 0
    assert ep.collisions == []
    assert _crossed_on_red(ep.steps) == 0
    # The adversary asks for +2.6 all the time; the shield makes the CAVs queue at red all the same.
    stopped = ep.steps.filter(pl.col("is_cav") & (pl.col("v") < 0.1) & (pl.col("phase") == "R"))
    assert stopped.height > 0


def test_glosa_differs_from_idm(episodes):
    a, b = episodes["idm"].steps, episodes["glosa"].steps
    assert a.height > 0 and b.height > 0
    joined = a.join(b, on=["veh_id", "t_s"], suffix="_g").filter("is_cav")
    assert (joined["v"] - joined["v_g"]).abs().max() > 0.5


def test_mpc_reaches_the_stop_line_at_or_after_green(episodes):
    ep = episodes["mpc"]
    assert ep.collisions == [] and _crossed_on_red(ep.steps) == 0
    reached = ep.steps.filter(pl.col("is_cav") & (pl.col("d") < 7.5))
    assert reached.height > 0
    # The plan itself never crosses before green: at red with 10 s to green, 30 m from the line.
    mpc = MpcController()
    plan = mpc.plan(np.array([30.0, 8.0, 10.0, 10.0, 0.0, 1000.0, 0.0, 0.0]))
    v = 8.0 + np.cumsum(plan) * 0.5
    x = np.cumsum(np.concatenate([[8.0], v[:-1]]) * 0.5 + 0.5 * plan * 0.25)
    t = np.arange(1, len(plan) + 1) * 0.5
    assert (x[t < 10.0] <= 30.0 + 1e-6).all()
    assert (plan >= F.ACTION_LOW - 1e-9).all() and (plan <= F.ACTION_HIGH + 1e-9).all()
    assert mpc.solve_times == [] and ep.decision_time_s > 0  # plan() is not a decision; act() is
    mpc.act(np.array([[30.0, 8.0, 10.0, 10.0, 0.0, 1000.0, 0.0, 0.0]]), ["v"])
    assert len(mpc.solve_times) == 1


def test_runs_are_deterministic_per_seed(site, session_root, episodes):
    again = run_episode(site, SCN, make_controller("mpc"), root=session_root)
    assert again.steps.equals(episodes["mpc"].steps)
    other = run_episode(site, ScenarioConfig(**{**SCN.as_dict(), "seed": 4}), make_controller("mpc"), root=session_root)
    assert not other.steps.equals(episodes["mpc"].steps)


def test_parallel_evaluation_equals_serial_and_summaries_follow_their_definitions(session_root):
    specs = [EpisodeSpec("idm", ScenarioConfig(**{**SCN.as_dict(), "seed": s, "duration_s": 150.0})) for s in (1, 2)]
    serial = evaluate(specs, session_root, workers=1)
    parallel = evaluate(specs, session_root, workers=2)
    assert serial.steps.collect().equals(parallel.steps.collect())
    summary = serial.summary()
    cav = summary.filter("is_cav").row(0, named=True)
    steps = serial.steps.filter("is_cav").collect()
    ttc = steps["ttc"].drop_nulls().clip(upper_bound=30.0)
    assert cav["ttc_mean"] == pytest.approx(ttc.mean())
    assert cav["ttc_cv"] == pytest.approx(ttc.std() / ttc.mean())
    # Near-miss rates over the steps where TTC is defined (the paper's), and over all steps beside them.
    assert cav["near_miss_2s"] == pytest.approx((steps["ttc"] < 2).sum() / steps["ttc"].count())
    assert cav["near_miss_2s_all_steps"] == pytest.approx((steps["ttc"] < 2).sum() / steps.height)
    assert cav["jerk_mean"] == pytest.approx(steps["jerk"].abs().mean())
    # Each episode's vehicles counted apart: the demand gives the same ids in every seed.
    assert cav["vehicles"] == steps.select("eval_id", "veh_id").n_unique() > steps["veh_id"].n_unique()
    assert set(serial.episodes["seed"]) == {1, 2}


def test_our_ttc_agrees_with_sumos_ssm_device(site, session_root, tmp_path):
    from pipelines.simulation.ssm import following_ttc

    scn = ScenarioConfig(volume="medium", mpr=0.5, seed=2, duration_s=200.0, warmup_s=30.0)
    ep = run_episode(site, scn, make_controller("mpc"), root=session_root, ssm_file=tmp_path / "ssm.xml")
    # SSM labels a step with the time at its start; our observation is taken at its end.
    ssm = following_ttc(tmp_path / "ssm.xml").with_columns(pl.col("t_s") + scn.step_s)
    ours = ep.steps.filter(pl.col("ttc").is_not_null() & (pl.col("ttc") < 30) & (pl.col("gap") < 150))
    joined = ours.join(ssm, left_on=["veh_id", "leader_id", "t_s"], right_on=["ego", "foe", "t_s"], how="left")
    assert ours.height > 200
    assert joined["ttc_ssm"].null_count() <= 0.02 * ours.height  # the same conflicts are seen
    matched = joined.filter(pl.col("ttc_ssm").is_not_null())
    rel = ((matched["ttc"] - matched["ttc_ssm"]).abs() / matched["ttc_ssm"])
    assert rel.max() < 0.01  # measured: median 0.03 %, max 0.3 %


def test_the_controller_takes_cavs_over_in_the_zone_and_only_zone_steps_are_recorded(site, session_root):
    scn = ScenarioConfig(**{**SCN.as_dict(), "zone_start_m": 120.0, "duration_s": 200.0})
    ep = run_episode(site, scn, make_controller("constant:-1.0"), root=session_root)
    steps = ep.steps
    assert steps.height > 0 and steps["d"].max() <= 120.0
    # Every CAV step in the zone is decided by the controller, no HDV step is.
    assert steps.filter("controlled")["is_cav"].all() and steps.filter("is_cav")["controlled"].all()
    # Upstream of the zone IDM drove the CAVs: they enter it at speed, then brake at 1 m/s² as told.
    veh = ep.vehicles.filter(pl.col("is_cav") & (pl.col("zone_s") > scn.warmup_s))
    entry = steps.join(veh.select("veh_id", pl.col("zone_s").alias("t_s")), on=["veh_id", "t_s"])
    assert entry.height > 3 and entry["v"].min() > 5.0
    assert (ep.vehicles["zone_s"] >= ep.vehicles["inserted_s"]).all()
    assert (ep.vehicles.drop_nulls("line_s")["line_s"] >= ep.vehicles.drop_nulls("line_s")["zone_s"]).all()


def test_a_policy_clips_states_outside_its_support_and_the_harness_counts_them(site, session_root, tmp_path):
    from models.crr import CRR, CRRConfig
    from models.inputs import NetworkInput
    from pipelines.simulation.controllers.learned import PolicyController

    n = len(F.STATE_NAMES)
    low, high = [-1e4] * n, [1e4] * n
    v = F.STATE_NAMES.index("v")
    low[v], high[v] = 8.0, 14.0  # a policy that has only seen vehicles moving at 8–14 m/s
    inputs = NetworkInput(tuple(F.STATE_NAMES), tuple(low), tuple(high), None, (0.0,) * n, (1.0,) * n)
    path = CRR(CRRConfig(seeds=(0,), hidden=(16,)), inputs).save(tmp_path / "narrow.pt")
    ep = run_episode(site, SCN, PolicyController(path), root=session_root)
    decided = ep.steps.filter("controlled")
    outside = (decided["v"] < 8.0) | (decided["v"] > 14.0)
    assert outside.any() and not outside.all()
    assert decided["ood"].to_list() == outside.to_list()
    assert not ep.steps.filter(~pl.col("controlled"))["ood"].any()


def _learned_policy(tmp_dir) -> str:
    from models.crr import CRR, CRRConfig
    from models.inputs import NetworkInput

    n = len(F.STATE_NAMES)
    return "policy:" + str(CRR(CRRConfig(seeds=(0,), hidden=(16,)), NetworkInput.unguarded(
        F.STATE_NAMES, np.zeros(n), np.ones(n))).save(tmp_dir / "contract.pt"))


CONTRACT = ("idm", "glosa", "mpc", "constant:2.6", "constant:-4.5", "learned")


@pytest.mark.parametrize("method", CONTRACT)
def test_every_controller_passes_the_safety_fixture(site, session_root, tmp_path_factory, method):
    """One contract for every controller, the learned policy included: on the same episode, no
    collision, no CAV over the stop line at red, speeds within [0, v_max], accelerations within the
    action bounds; `act` and `out_of_support` answer one value per vehicle."""
    ref = _learned_policy(tmp_path_factory.mktemp("contract")) if method == "learned" else method
    ctrl = make_controller(ref)
    obs = np.array([[150.0, 12.0, 20.0, 0.0, 1.0, 30.0, -1.0, 0.0], [10.0, 0.0, 5.0, 5.0, 0.0, 1000.0, 0.0, 0.0]])
    if ctrl.external:
        acts = np.asarray(ctrl.act(obs, ["a", "b"]))
        assert acts.shape == (2,) and (acts >= F.ACTION_LOW).all() and (acts <= F.ACTION_HIGH).all()
    assert ctrl.out_of_support(obs).shape == (2,) and ctrl.out_of_support(obs).dtype == bool
    scn = ScenarioConfig(**{**SCN.as_dict(), "duration_s": 180.0})
    ep = run_episode(site, scn, ctrl, root=session_root)
    cav = ep.steps.filter("is_cav")
    assert cav.height > 50 and ep.collisions == [] and _crossed_on_red(ep.steps) == 0
    assert cav["v"].min() >= 0 and cav["v"].max() <= IDM_PARAMS["maxSpeed"] + 1e-6
    if ctrl.external:
        assert cav["a"].max() <= F.ACTION_HIGH + 1e-6 and cav["controlled"].all()
    else:
        assert not ep.steps["controlled"].any() and not ep.steps["ood"].any()


def test_shield_cut_is_what_the_law_took_off_for_the_leader_or_the_signal():
    from pipelines.simulation.harness import shield_cut

    v_max, dt = IDM_PARAMS["maxSpeed"], 0.5
    accel = np.array([2.6, 2.6, -1.0, 9.0, 2.6, -4.5])
    a_idm = np.array([-3.0, 2.6, -2.0, 1.0, (v_max - 13.9) / dt, -0.2 / dt])
    v = np.array([10.0, 10.0, 10.0, 10.0, 13.9, 0.2])
    cut = shield_cut(accel, a_idm, v, dt)
    # braked for a leader: 5.6 taken off; bound not binding; a cut of a brake command; an action
    # clipped to its bound first (2.6 − 1.0); the speed limit alone, not the law's safety; braking
    # harder than to a standstill (−4.5 against the bound −0.4 for v = 0.2) is not a cut.
    assert cut == pytest.approx([5.6, 0.0, 1.0, 1.6, 0.0, 0.0])


def test_the_law_cuts_an_adversary_that_floors_it_and_never_one_braking_at_the_limit(episodes, site, session_root):
    from pipelines.metrics import SHIELD_CUT_MPS2

    floored = episodes["constant:2.6"].steps
    cav = floored.filter("controlled")
    # +2.6 all the time: the law brakes for every queue and red; where the leader or the signal
    # lets it, the command goes through.
    assert (cav["shield_cut"] > SHIELD_CUT_MPS2).mean() > 0.3 and (cav["shield_cut"] == 0).any()
    assert (floored.filter(~pl.col("controlled"))["shield_cut"] == 0).all()
    assert (episodes["idm"].steps["shield_cut"] == 0).all()  # IDM decides nothing: the law never cuts
    scn = ScenarioConfig(**{**SCN.as_dict(), "duration_s": 150.0})
    # Braking at the law's own limit leaves it nothing to take off (at −1 m/s² it still brakes harder
    # behind a slower leader: that is a cut).
    braking = run_episode(site, scn, make_controller("constant:-4.5"), root=session_root).steps
    assert braking.filter("controlled").height > 50 and (braking["shield_cut"] == 0).all()
