"""The MDP builder on cases where every value is known by arithmetic (tests/mdp_cases.py)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import polars as pl
import pytest

from pipelines import features as F
from pipelines.drops.mdp import VARIANTS, MdpConfig, assign_split, build_transitions
from pipelines.schemas import MdpTransitions
from tests.drops import mdp_cases as C

#: No smoothing, so that speeds are exactly the hand-written ones.
CFG = MdpConfig(speed_smoothing_s=0.0)


@pytest.fixture(scope="module")
def build():
    return build_transitions(C.raw_table(), C.signal_table(), C.META, CFG)


def _ep(build, car):
    return build.transitions.filter(pl.col("car_id") == car).sort("step")


def test_every_vehicle_is_accounted_for(build):
    acc = {r["car_id"]: r for r in build.accounting.iter_rows(named=True)}
    assert set(acc) == set(range(1, 12))
    kept = {c for c, r in acc.items() if r["kept"]}
    assert kept == {1, 2, 3, 4, 5, 6}
    assert acc[7]["reason"] == "not_on_study_lanes"
    assert acc[8]["reason"] == "wrong_direction"
    assert acc[9]["reason"] == "path_too_short" and acc[9]["path_m"] == pytest.approx(10.0)
    assert acc[10]["reason"] == "no_transition"
    assert acc[11]["reason"] == "not_on_study_lanes"
    assert build.drop_counts == {"not_on_study_lanes": 2, "wrong_direction": 1, "no_transition": 1,
                                 "path_too_short": 1}
    assert set(build.transitions["car_id"]) == kept


def test_closing_on_a_leader(build):
    ego = _ep(build, 2)
    t = np.arange(0, 2.5, 0.5)
    assert ego["step"].to_list() == list(range(5)) and ego["episode_id"][0] == "hand/2"
    np.testing.assert_allclose(ego["t_s"], t)
    np.testing.assert_allclose(ego["d"], 71 - 12 * t)
    np.testing.assert_allclose(ego["d_next"], 71 - 12 * (t + 0.5))
    np.testing.assert_allclose(ego["v"], 12.0)
    np.testing.assert_allclose(ego["dd"], 6 - 2 * t)  # leader's tail at 100 − (40 + 10t − 5)
    np.testing.assert_allclose(ego["dv"], -2.0)
    np.testing.assert_allclose(ego["da"], 0.0)
    assert ego["leader_id"].to_list() == [1] * 5
    np.testing.assert_allclose(ego["a"], 0.0)
    np.testing.assert_allclose(ego["jerk"], 0.0)
    ttc = (6 - 2 * (t + 0.5)) / 2  # at t+1: 2.5, 2.0, 1.5, 1.0, 0.5
    np.testing.assert_allclose(ego["ttc"], ttc)
    np.testing.assert_allclose(ego["r_e"], 6.0)
    np.testing.assert_allclose(ego["r_u"], 0.0)
    r_s = [0.0, 0.0, 100 * math.log(0.75), 100 * math.log(0.5), 100 * math.log(0.25)]
    np.testing.assert_allclose(ego["r_s"], r_s)
    np.testing.assert_allclose(ego["r_slow"], 0.0)
    np.testing.assert_allclose(ego["r"], 6.0 + np.array(r_s))
    # Green until 10 s.
    np.testing.assert_allclose(ego["t_cur"], 10 - t)
    np.testing.assert_allclose(ego["t_next"], 0.0)
    np.testing.assert_allclose(ego["p_cur"], 1.0)
    # The track ends before the stop line: truncated, not terminal.
    assert ego["truncated"].to_list() == [False] * 4 + [True]
    assert not ego["terminal"].any()
    lead = _ep(build, 1)
    assert lead["leader_id"].null_count() == 5
    np.testing.assert_allclose(lead["dd"], 1000.0)
    np.testing.assert_allclose(lead["ttc"].fill_null(-1.0), -1.0)


def test_a_stop_at_red(build):
    ego = _ep(build, 3)
    tau = np.arange(0, 8, 0.5)
    t = 14 + tau
    v = np.maximum(12 - 3 * tau, 0.0)
    assert ego.height == 16
    np.testing.assert_allclose(ego["v"], v)
    np.testing.assert_allclose(ego["d"], 100 - C._stop_y(tau))
    np.testing.assert_allclose(ego["a"], np.where(tau < 4, -3.0, 0.0))
    # The action drops from −3 to 0 when the car stands: jerk 6 m/s³, 2 over the threshold.
    np.testing.assert_allclose(ego["jerk"], np.where(tau == 4, 6.0, 0.0))
    np.testing.assert_allclose(ego["r_u"], np.where(tau == 4, -2.0, 0.0))
    np.testing.assert_allclose(ego["r_e"], np.where(tau < 4, 5.625 - 1.5 * tau, 0.0))
    np.testing.assert_allclose(ego["r_slow"], np.where(v < 0.5, -5.0, 0.0))
    np.testing.assert_allclose(ego["r"], ego["r_e"] + ego["r_u"] + ego["r_slow"])
    # Red from 14 s to 40 s: time left and time to green are the same.
    np.testing.assert_allclose(ego["t_cur"], 40 - t)
    np.testing.assert_allclose(ego["t_next"], 40 - t)
    np.testing.assert_allclose(ego["p_cur"], 0.0)
    np.testing.assert_allclose(ego["dd"], 1000.0)  # no leader
    assert ego["truncated"][-1] and not ego["terminal"].any()
    np.testing.assert_allclose(ego["d"][-1], 1.0)


def test_a_leader_that_changes_lane_stops_being_the_leader(build):
    ego = _ep(build, 4)
    tau = np.arange(0, 4, 0.5)
    assert ego["leader_id"].to_list() == [5, 5, 5, 5] + [None] * 4
    np.testing.assert_allclose(ego["dd"], np.where(tau < 2, 25.0, 1000.0))
    np.testing.assert_allclose(ego["dv"], 0.0)
    assert ego["leader_id_next"].to_list() == [5, 5, 5] + [None] * 5
    np.testing.assert_allclose(ego["t_cur"], 60 - (40 + tau))  # green 40–60 s


def test_crossing_the_stop_line_is_terminal_and_a_fragment_still_leads(build):
    ego = _ep(build, 6)
    tau = np.arange(0, 3, 0.5)
    np.testing.assert_allclose(ego["d"], 30 - 10 * tau)
    assert ego["terminal"].to_list() == [False] * 5 + [True]
    assert not ego["truncated"].any()
    np.testing.assert_allclose(ego["d_next"][-1], 0.0)
    # Past the line ego is in the intersection box, where car 11 crosses nearer: still no leader.
    assert ego["leader_id_next"][-1] is None and ego["dd_next"][-1] == 1000.0 and ego["r_s"][-1] == 0.0
    # Car 9 (a dropped 10 m fragment) leads car 6 while both are in view.
    assert ego["leader_id"].to_list() == [9, 9, 9, None, None, None]
    np.testing.assert_allclose(ego["dd"][:3], 10.0)
    acc = build.accounting.filter(pl.col("car_id") == 6)
    assert acc["path_m"][0] == pytest.approx(30.0)


def test_a_gap_in_the_signal_log_is_repaired_with_average_durations():
    full = build_transitions(C.raw_table(), C.signal_table(), C.META, CFG)
    gappy = [iv for iv in C.SIGNAL_S if iv != ("G", 40, 60)]
    repaired = build_transitions(C.raw_table(), C.signal_table(gappy), C.META, CFG)
    assert full.spat.repaired_s == 0 and full.spat.gaps == 0
    assert repaired.spat.gaps == 1 and repaired.spat.filled_s == pytest.approx(20.0)
    assert repaired.spat.repaired_s == pytest.approx(48.5 - 40.0)  # the part inside the recording
    # The averages (G 10 s from the one complete-enough green) are scaled to fill the 20 s gap exactly.
    for col in ("t_cur", "t_next", "p_cur", "t_cur_next", "t_next_next", "p_cur_next"):
        np.testing.assert_allclose(repaired.transitions[col], full.transitions[col], err_msg=col)


def test_overlapping_signal_intervals_are_trimmed():
    overlapping = [("G", 0, 10), ("Y", 9, 14), ("R", 14, 40), ("G", 40, 60), ("Y", 60, 64), ("R", 64, 90)]
    b = build_transitions(C.raw_table(), C.signal_table(overlapping), C.META, CFG)
    assert b.spat.overlap_s == pytest.approx(1.0)
    ego = _ep(b, 2)  # green now ends at 9 s
    np.testing.assert_allclose(ego["t_cur"], 9 - np.arange(0, 2.5, 0.5))


def test_the_contract_holds_and_refuses_a_broken_table(build):
    MdpTransitions.validate(build.transitions)
    broken = build.transitions.with_columns(
        pl.when(pl.col("step") == 2).then(pl.lit(99)).otherwise(pl.col("step")).alias("step"))
    with pytest.raises(Exception, match="steps_contiguous_from_zero"):
        MdpTransitions.validate(broken)
    no_leader_but_gap = build.transitions.with_columns(
        pl.when(pl.col("leader_id").is_null()).then(5.0).otherwise(pl.col("dd")).alias("dd"))
    with pytest.raises(Exception, match="leader_defaults_exactly_without_leader"):
        MdpTransitions.validate(no_leader_but_gap)
    nan = build.transitions.with_columns(pl.lit(float("nan")).alias("dv"))
    with pytest.raises(Exception, match="'dv' contains null"):
        MdpTransitions.validate(nan)
    inf = build.transitions.with_columns(pl.lit(float("inf")).alias("r"))
    with pytest.raises(Exception, match="finite"):
        MdpTransitions.validate(inf)


def test_each_ablation_removes_exactly_its_feature_or_term(build):
    base = build.transitions
    full = set(F.STATE_NAMES)
    assert set(CFG.variant("full").state_features()) == full
    assert full - set(CFG.variant("relvel_minus").state_features()) == {"dv", "da"}
    assert full - set(CFG.variant("spat_minus").state_features()) == {"t_cur", "t_next", "p_cur"}
    for name, term in (("jerk_minus", "r_u"), ("slowpen_minus", "r_slow")):
        v = build_transitions(C.raw_table(), C.signal_table(), C.META, CFG.variant(name)).transitions
        np.testing.assert_allclose(base["r"] - v["r"], base[term])
        assert (base[term] != 0).any()
        assert v.drop("r").equals(base.drop("r"))
        assert set(CFG.variant(name).state_features()) == full
    for name in ("relvel_minus", "spat_minus"):  # state ablations leave the rewards alone
        v = build_transitions(C.raw_table(), C.signal_table(), C.META, CFG.variant(name)).transitions
        assert v.equals(base)
    assert set(VARIANTS) == {"full", "relvel_minus", "spat_minus", "jerk_minus", "slowpen_minus"}


def test_reward_weights_scale_their_terms(build):
    cfg = dataclasses.replace(CFG, reward=dataclasses.replace(CFG.reward, w1=2.0, w2=0.5, w3=3.0))
    v = build_transitions(C.raw_table(), C.signal_table(), C.META, cfg).transitions
    b = build.transitions
    np.testing.assert_allclose(v["r"], 2 * b["r_e"] + 0.5 * b["r_u"] + 3 * b["r_s"] + b["r_slow"])


def test_speed_smoothing_removes_tracker_noise():
    raw = C.raw_table()
    noisy = raw.with_columns(
        (pl.col("speed_mps") + pl.when(pl.col("frame") % 2 == 0).then(0.3).otherwise(-0.3)
         * (pl.col("speed_mps") > 1)).alias("speed_mps"))
    smooth = build_transitions(noisy, C.signal_table(), C.META, MdpConfig()).transitions
    ego = smooth.filter(pl.col("car_id") == 2)
    assert (ego["v"] - 12.0).abs().max() < 0.05
    assert ego["jerk"].abs().max() < 0.5


def test_config_round_trip_and_unknown_fields():
    cfg = MdpConfig().variant("jerk_minus")
    assert MdpConfig.from_dict(cfg.as_dict()) == cfg
    with pytest.raises(ValueError, match="unknown MDP config field"):
        MdpConfig.from_dict({"min_path": 10})
    with pytest.raises(ValueError, match="unknown reward config field"):
        MdpConfig.from_dict({"reward": {"w4": 1.0}})
    with pytest.raises(ValueError, match="unknown variant"):
        MdpConfig().variant("nope")


def test_split_is_by_episode_and_stable():
    ids = pl.Series([f"d/{i}" for i in range(2000)])
    a = assign_split(ids, 0.2, seed=0)
    assert a.equals(assign_split(ids, 0.2, seed=0))
    assert 0.15 < (a == "validation").mean() < 0.25
    assert not a.equals(assign_split(ids, 0.2, seed=1))


def test_a_synthetic_drop_gives_valid_episodes_and_accounts_for_every_vehicle(small_drop):
    from pipelines.drops.ingest import read_drop

    drop = read_drop(small_drop)
    b = build_transitions(drop.trajectories, drop.signal_timing, drop.meta)
    t = b.transitions
    assert t["episode_id"].n_unique() >= 5
    assert b.accounting.height == drop.trajectories["car_id"].n_unique()
    assert b.accounting["kept"].sum() == t["episode_id"].n_unique()
    assert t["terminal"].sum() >= 1  # some vehicles cross the stop line within the minute
    # Southbound only, on the study lanes, before the stop line.
    assert t["lane_id"].is_in(drop.meta.study_approach["lanes"]).all() and (t["d"] > 0).all()
    assert (t["v"] <= 20).all()
