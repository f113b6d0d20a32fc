"""The training benchmark's JSON, run tiny: its keys and plausible values, with and without d3rlpy."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from models.hardware import PRECISION_ENV, default_precision, native_bf16
from models.training_speed import (bench_data, bench_train, bench_tune, d3rlpy_missing, near_hardware, seed_step_gflop,
                                   standardise, tensor_data)
from models.inputs import NetworkInput
from pipelines import features as F

TINY = {"seeds": 2, "steps": 3, "repeats": 1, "batch_size": 32, "hidden": (16, 16), "transitions": 2_000}
KEYS = {"algo", "precision", "seed_steps_per_s", "ensemble_steps_per_s", "by_precision", "seeds", "batch_size",
        "hidden", "d3rlpy_steps_per_s", "ratio", "goal_ratio", "gflop_per_seed_step", "d3rlpy_gflop_per_step",
        "hardware_fraction", "ceiling_ratio"}
NEAR = {"matmul_gflops", "achieved_gflops", "hardware_fraction", "ceiling_seed_steps_per_s", "ceiling_ratio"}


def test_data_is_real_shaped_and_the_same_for_both_sides():
    arrays = standardise(bench_data(1_000))
    data = tensor_data(arrays)
    assert data.s.shape == (1_000, len(F.STATE_NAMES)) and data.a.shape == (1_000, 1)
    assert F.ACTION_LOW <= float(data.a.min()) and float(data.a.max()) <= F.ACTION_HIGH
    np.testing.assert_array_equal(data.s.numpy(), arrays["observations"])  # d3rlpy's MDPDataset takes these
    # s' is the next row inside an episode; an episode ends with a terminal or a timeout, never both.
    inside = (arrays["terminals"] + arrays["timeouts"]) == 0
    np.testing.assert_array_equal(arrays["next_observations"][:-1][inside[:-1]], arrays["observations"][1:][inside[:-1]])
    assert not np.any(arrays["terminals"] * arrays["timeouts"])
    assert arrays["terminals"].sum() > 0 and arrays["timeouts"].sum() > 0


@pytest.mark.parametrize("algo", ["crr", "bcq"])
def test_ours_alone_reports_the_keys_and_says_why_d3rlpy_is_missing(algo):
    res = bench_train(algo, **TINY, d3rlpy=False)
    assert KEYS <= set(res) and res["algo"] == algo
    assert res["seeds"] == 2 and res["batch_size"] == 32 and res["hidden"] == [16, 16]
    assert set(res["by_precision"]) == {"fp32", "bf16"}
    assert res["precision"] == default_precision() and res["by_precision"]["fp32"]["seed_steps_per_s"] > 0
    for name, p in res["by_precision"].items():  # seed-steps: one gradient step of each of the seeds
        if name != res["precision"] and name != "fp32":  # bf16 on a CPU without it: left out, saying why
            assert p["seed_steps_per_s"] is None and all(p[k] is None for k in NEAR)
            assert ("pins the default" if native_bf16("cpu") else "no bf16 in hardware") in p["skipped"]
            continue
        assert p["seed_steps_per_s"] == pytest.approx(p["ensemble_steps_per_s"] * 2, rel=0.01)
        assert NEAR <= set(p) and p["matmul_gflops"] > 0 and p["ceiling_ratio"] is None  # no d3rlpy here
        assert p["achieved_gflops"] == pytest.approx(p["seed_steps_per_s"] * res["gflop_per_seed_step"], rel=0.01)
        assert p["hardware_fraction"] == pytest.approx(p["achieved_gflops"] / p["matmul_gflops"], rel=0.01, abs=0.001)
    assert res["seed_steps_per_s"] == res["by_precision"][res["precision"]]["seed_steps_per_s"]
    assert res["d3rlpy_steps_per_s"] is None and res["ratio"] is None
    assert res["d3rlpy_skipped"]
    json.dumps(res)  # one JSON object


def _crr_gflop(d: int, hidden: tuple[int, int], batch: int, m: int) -> float:
    """CRR's seed-step counted by hand from its passes (`models.crr`), matmuls at 2 FLOP per
    multiply-add: a pass of r rows through an MLP d → h1 → h2 → k is 2r(d·h1 + h1·h2 + h2·k); a
    backward pass computes each layer's weight gradient and, but for the first (the data needs
    none), its input gradient, each as much as the layer's forward."""
    h1, h2 = hidden

    def fwd(d_in, k):
        return 2 * (d_in * h1 + h1 * h2 + h2 * k)

    def bwd(d_in, k):
        return 2 * (d_in * h1 + 2 * (h1 * h2 + h2 * k))

    actor, critic = (d, 2), (d + 1, 1)
    per_row = (fwd(*actor) + 2 * fwd(*critic)  # target: π(s') and both target twins at (s', a')
               + 2 * (fwd(*critic) + bwd(*critic))  # the twins' TD loss
               + fwd(*actor) + bwd(*actor)  # the actor's weighted log-likelihood
               + (1 + m) * 2 * fwd(*critic))  # the advantage: both twins at the data's and m policy actions
    return per_row * batch / 1e9


@pytest.mark.parametrize("seeds,hidden,batch,m", [(1, (256, 256), 256, 4), (3, (32, 16), 64, 2)])
def test_the_flop_count_is_crrs_passes_and_the_same_for_every_seed(seeds, hidden, batch, m):
    """The counter sees exactly the matmuls the update's passes do, and an ensemble of any size
    does per seed what one seed does alone: nothing is computed twice or thrown away."""
    from models.crr import CRR, CRRConfig

    data = tensor_data(standardise(bench_data(1_000)))
    cfg = CRRConfig(seeds=tuple(range(seeds)), hidden=hidden, batch_size=batch, n_action_samples=m)
    assert seed_step_gflop(CRR, cfg, data) == pytest.approx(_crr_gflop(len(F.STATE_NAMES), hidden, batch, m), rel=1e-9)


def test_bcqs_flop_count_per_seed_does_not_grow_with_the_ensemble():
    from models.bcq import BCQ, BCQConfig

    data = tensor_data(standardise(bench_data(1_000)))
    one, three = (seed_step_gflop(BCQ, BCQConfig(seeds=tuple(range(n)), hidden=(32, 32), batch_size=64), data)
                  for n in (1, 3))
    assert one > 0 and three == pytest.approx(one, rel=1e-9)


def test_near_hardware_figures():
    out = near_hardware(seed_steps_per_s=50.0, gflop=0.8, matmul_gflops=80.0, d3rlpy_steps_per_s=40.0)
    assert out == {"matmul_gflops": 80.0, "achieved_gflops": 40.0, "hardware_fraction": 0.5,
                   "ceiling_seed_steps_per_s": 100.0, "ceiling_ratio": 2.5}
    assert near_hardware(0.123456, 0.001, 12.3456, None)["achieved_gflops"] == 0.0001235  # significant digits
    assert near_hardware(50.0, 0.8, 80.0, None)["ceiling_ratio"] is None


def test_bf16_is_timed_where_it_is_the_default(monkeypatch):
    monkeypatch.setenv(PRECISION_ENV, "bf16")  # as on a CPU with bf16 in hardware
    res = bench_train("crr", **TINY, d3rlpy=False)
    assert res["precision"] == "bf16" and res["cpu"] and isinstance(res["native_bf16"], bool)
    assert all(p["seed_steps_per_s"] > 0 for p in res["by_precision"].values())


@pytest.mark.parametrize("has_bf16", [True, False])
def test_a_bf16_left_out_says_the_reason_that_holds(monkeypatch, has_bf16):
    import models.training_speed as bench

    monkeypatch.setenv(PRECISION_ENV, "fp32")
    monkeypatch.setattr(bench, "native_bf16", lambda device="cpu": has_bf16)
    skipped = bench.bench_train("crr", **TINY, d3rlpy=False)["by_precision"]["bf16"]["skipped"]
    assert ("ILSG_PRECISION=fp32 pins the default" in skipped) == has_bf16
    assert ("no bf16 in hardware" in skipped) == (not has_bf16)


@pytest.mark.parametrize("algo", ["crr", "bcq"])
def test_side_by_side_with_d3rlpy(algo):
    why = d3rlpy_missing()
    if why:
        pytest.skip(f"d3rlpy side not run: {why}")
    res = bench_train(algo, **TINY, d3rlpy=True)
    assert res["d3rlpy"] == "2.8.1" and res["d3rlpy_skipped"] is None and res["d3rlpy_steps_per_s"] > 0
    assert res["ratio"] == pytest.approx(res["seed_steps_per_s"] / res["d3rlpy_steps_per_s"], rel=0.01, abs=0.006)  # rounded to 2 decimals
    # the two sides do the same work, to within what each leaves out (ours: the critics' weight
    # gradients in an actor loss through them, d3rlpy's: nothing of the kind)
    assert res["gflop_per_seed_step"] == pytest.approx(res["d3rlpy_gflop_per_step"], rel=0.15)
    assert res["ceiling_ratio"] == pytest.approx(res["by_precision"][res["precision"]]["ceiling_seed_steps_per_s"]
                                                 / res["d3rlpy_steps_per_s"], rel=0.02)


def test_tuning_generation_benchmark_times_the_same_trials_both_ways():
    res = bench_tune(trials=3, seeds=2, steps=2, transitions=2_000, hidden=(16, 16))
    assert sum(res["batch_size_groups"].values()) == 3
    assert res["ensemble_trials_per_hour"] > 0 and res["sequential_trials_per_hour"] > 0
    assert res["ratio"] == pytest.approx(res["ensemble_trials_per_hour"] / res["sequential_trials_per_hour"], rel=0.02, abs=0.006)


def test_requiring_d3rlpy_without_it_is_a_clear_error(monkeypatch):
    import models.training_speed as bench

    monkeypatch.setattr(bench, "d3rlpy_missing", lambda: "d3rlpy is not installed (pip install -e '.[bench]')")
    with pytest.raises(RuntimeError, match=r"\.\[bench\]"):
        bench.bench_train(**TINY, d3rlpy=True)


def test_cli_prints_one_json_object():
    from ilsg_cli.main import cli

    out = CliRunner().invoke(cli, ["bench", "train", "--seeds", "1", "--steps", "2", "--repeats", "1",
                                   "--batch-size", "16", "--hidden", "8,8", "--no-d3rlpy", "--json"])
    assert out.exit_code == 0, out.output
    res = json.loads(out.output)
    assert KEYS <= set(res) and res["hidden"] == [8, 8] and res["seeds"] == 1


# -- what the speed work changed in training (guards for the figures above) --------------------

from tests.models.test_algorithms import bandit  # noqa: E402  (the same bandit as the algorithm tests)

def _bandit_crr(**kw):
    from models.crr import CRR, CRRConfig

    d = len(F.STATE_NAMES)
    config = CRRConfig(**{"hidden": (32, 32), "batch_size": 64, **kw.pop("config", {})})
    return CRR(config, NetworkInput.unguarded(tuple(F.STATE_NAMES), np.zeros(d), np.ones(d)), **kw)


def test_fit_in_parts_trains_as_one_fit():
    """Each member's batch stream goes on across `fit` calls (epochs no longer replay one stream)."""
    data, states = bandit(seed=5, terminal_share=0.5), np.random.default_rng(0).normal(size=(10, 8))
    whole, parts = _bandit_crr(config={"seeds": (0, 1)}), _bandit_crr(config={"seeds": (0, 1)})
    whole.fit(data, 12)
    parts.fit(data, 5)
    parts.fit(data, 7)
    np.testing.assert_array_equal(parts.act(states), whole.act(states))


def test_bf16_keeps_the_ensemble_exact_and_finds_the_best_action():
    data, states = bandit(best=1.0), np.random.default_rng(2).normal(size=(200, 8))
    both = _bandit_crr(config={"seeds": (4, 9)}, precision="bf16")
    both.fit(data, 15)
    alone = _bandit_crr(config={"seeds": (9,)}, precision="bf16")
    alone.fit(data, 15)
    np.testing.assert_allclose(alone.act(states, member=0), both.act(states)[1], atol=1e-5)
    crr = _bandit_crr(config={"actor_lr": 1e-3, "critic_lr": 1e-3}, precision="bf16")
    crr.fit(data, 600)
    assert abs(crr.act(states, member=0).mean() - 1.0) < 0.3


def test_an_unsupported_precision_is_refused():
    with pytest.raises(ValueError, match="fp16"):
        _bandit_crr(precision="fp16")


@pytest.mark.parametrize("name", ["bc", "bcq", "crr", "td3"])
def test_every_algorithm_trains_in_bf16_member_for_member(name):
    from models import algorithm_class
    from tests.models.test_algorithms import INPUTS, SMALL

    cls, data, states = algorithm_class(name), bandit(seed=3, terminal_share=0.5), np.random.default_rng(4).normal(size=(50, 8))
    both = cls(cls.config_class(**SMALL, seeds=(4, 9)), INPUTS, precision="bf16")
    both.fit(data, 10)
    alone = cls(cls.config_class(**SMALL, seeds=(9,)), INPUTS, precision="bf16")
    alone.fit(data, 10)
    np.testing.assert_allclose(alone.act(states, member=0), both.act(states)[1], atol=1e-4)
    assert np.isfinite(both.act(states)).all()
