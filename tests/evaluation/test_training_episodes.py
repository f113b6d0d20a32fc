"""Short SUMO episodes of a policy (training curves and tuning): one row per member, in its zone."""

from models.crr import CRR, CRRConfig
from pipelines.evaluation.training_episodes import curve_evaluator, policy_returns, training_scenario
from tests.models.test_algorithms import INPUTS


def test_policy_returns_per_member_from_sumo(session_root):
    model = CRR(CRRConfig(seeds=(0, 1), hidden=(16,), batch_size=32), INPUTS)
    evals = policy_returns(model, episodes=1, seed=3, home=str(session_root.home), max_steps=40)
    assert [e["member"] for e in evals] == [0, 1]
    assert all(isinstance(e["return"], float) and e["jerk_mean"] >= 0 for e in evals)
    assert all(0.0 <= e["reached_share"] <= 1.0 and e["travel_time_mean"] > 0 for e in evals)
    # The evaluator training and tuning are given runs the same episodes.
    assert training_scenario(model.inputs).zone_start_m == 210.0  # unguarded: the site's field of view
    rows = curve_evaluator(1, home=str(session_root.home))(model)
    assert [r["member"] for r in rows] == [0, 1]


def test_the_curve_in_worker_processes_is_the_curve_in_this_one(session_root):
    import numpy as np

    from tests.models.test_algorithms import bandit

    model = CRR(CRRConfig(seeds=(0, 1), hidden=(16,), batch_size=32, actor_lr=1e-3), INPUTS)
    model.fit(bandit(seed=2), steps=20)  # members that differ
    here = curve_evaluator(2, home=str(session_root.home))(model)
    pooled = curve_evaluator(2, home=str(session_root.home), workers=2)
    try:
        there = pooled(model)
        again = pooled(model)  # the same workers, a second epoch
    finally:
        pooled.close()
    assert [r["member"] for r in there] == [0, 1] and there == again
    for a, b in zip(here, there):
        assert a.keys() == b.keys()
        for k in a:
            assert (a[k] is None and b[k] is None) or np.isclose(a[k], b[k], rtol=1e-6), k
