"""The training benchmarks: CRR's and BCQ's seed-steps per second (one gradient step of one seed),
our seeds trained as one ensemble next to d3rlpy 2.8.1's same algorithm on the same data, network
sizes and batch, in the same run; and a tuning generation as one ensemble against its trials one
after another.

Both sides are timed as their training loops run them, minus logging: ours is `Algorithm.fit`
(batches gathered on the device a chunk at a time, one `update` per step); d3rlpy's is what its
`fitter` does per step, `sample_transition_batch` then `update`. The sides take turns, best of
`repeats` each, because this machine's speed wanders with its neighbours' load (STACK-NOTES):
compare figures within one run only. d3rlpy is the optional `bench` extra, never imported
elsewhere; without it the d3rlpy figures are None and `d3rlpy_skipped` says why.

How near the hardware a figure is, it says itself: the matmul FLOPs of one seed-step (counted by
torch's FlopCounterMode over a real step, d3rlpy's too, so the two sides are seen to do the same
work), the speed of this CPU's kernel for the update's largest matmul timed in the same turns, and
from the two the fraction of that speed a step reaches and the ceiling it puts on seed-steps/s and
on the ratio to d3rlpy (a program doing this update's matmuls at that speed and nothing else).
"""

from __future__ import annotations

import dataclasses
import importlib.util
import logging
import sys
import time

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

from models.hardware import PRECISION_ENV, default_precision, machine, native_bf16, precision_for
from models.bcq import BCQ, BCQConfig
from models.crr import CRR, CRRConfig
from models.data import TensorData
from models.inputs import NetworkInput
from pipelines import features as F

D3RLPY_VERSION = "2.8.1"
#: Issue #13's goal: our seed-steps/s at least this many times d3rlpy's.
GOAL_RATIO = 10.0
#: Steps in a synthetic episode; its last transition is terminal one time in four, else a timeout.
EPISODE_STEPS = 200


def bench_data(transitions: int = 30_000, seed: int = 0) -> dict[str, np.ndarray]:
    """Real-shaped synthetic transitions: the 8 state features as random walks in episodes, actions
    uniform in the bounds, s' the next row of the episode (d3rlpy reads it so from `observations`)."""
    rng = np.random.default_rng(seed)
    d = len(F.STATE_NAMES)
    obs = np.cumsum(rng.normal(0.0, 0.1, size=(transitions + 1, d)), axis=0).astype(np.float32)
    ends = np.zeros(transitions, dtype=bool)
    ends[EPISODE_STEPS - 1::EPISODE_STEPS] = True
    ends[-1] = True
    terminal_end = rng.random(transitions) < 0.25
    actions = rng.uniform(F.ACTION_LOW, F.ACTION_HIGH, size=(transitions, 1)).astype(np.float32)
    return {"observations": obs[:-1], "next_observations": obs[1:], "actions": actions,
            "rewards": (-(actions[:, 0] - 0.5) ** 2 - 0.01 * np.abs(obs[:-1, 0])).astype(np.float32),
            "terminals": (ends & terminal_end).astype(np.float32), "timeouts": (ends & ~terminal_end).astype(np.float32)}


def standardise(arrays: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """States on the dataset's scale (as `models.data.from_transitions` puts them), for both sides."""
    s = arrays["observations"]
    mean, std = s.mean(axis=0), s.std(axis=0) + 1e-6
    return {**arrays, "observations": (s - mean) / std, "next_observations": (arrays["next_observations"] - mean) / std,
            "mean": mean, "std": std}


def tensor_data(arrays: dict[str, np.ndarray]) -> TensorData:
    """Standardised arrays as our TensorData."""
    def t(x):
        return torch.from_numpy(np.ascontiguousarray(x, dtype=np.float32))

    return TensorData(s=t(arrays["observations"]), a=t(arrays["actions"]), r=t(arrays["rewards"]),
                      s2=t(arrays["next_observations"]), terminal=t(arrays["terminals"]),
                      inputs=NetworkInput.unguarded(tuple(F.STATE_NAMES), arrays["mean"], arrays["std"]))


def d3rlpy_missing() -> str | None:
    """Why d3rlpy cannot be benchmarked here, or None when it can."""
    if importlib.util.find_spec("d3rlpy") is None:
        return "d3rlpy is not installed (pip install -e '.[bench]')"
    from importlib.metadata import version

    if version("d3rlpy") != D3RLPY_VERSION:
        return f"d3rlpy {version('d3rlpy')} is installed, the benchmark compares with {D3RLPY_VERSION}"
    return None


def d3rlpy_crr(arrays: dict[str, np.ndarray], cfg: CRRConfig):
    """d3rlpy's CRR with our config mapped onto its CRRConfig fields, built on an MDPDataset of the
    same standardised arrays (so no observation scaler; actions min-max scaled from our bounds to
    [−1, 1], as its Gaussian policy expects); returns (algo, dataset)."""
    import d3rlpy
    from d3rlpy.algos import CRRConfig as D3CRRConfig
    from d3rlpy.models.encoders import VectorEncoderFactory
    from d3rlpy.preprocessing import MinMaxActionScaler

    _quiet_d3rlpy()
    dataset = d3rlpy.dataset.MDPDataset(arrays["observations"], arrays["actions"], arrays["rewards"],
                                        arrays["terminals"], timeouts=arrays["timeouts"])
    config = D3CRRConfig(
        actor_learning_rate=cfg.actor_lr, critic_learning_rate=cfg.critic_lr, batch_size=cfg.batch_size,
        gamma=cfg.gamma, beta=cfg.beta, n_action_samples=cfg.n_action_samples,
        advantage_type="mean",  # ours: V(s) as the mean over the m sampled actions
        weight_type=cfg.advantage_type, max_weight=cfg.weight_cap, n_critics=2,
        target_update_type=cfg.target_update_type, target_update_interval=cfg.target_update_interval, tau=cfg.tau,
        actor_encoder_factory=VectorEncoderFactory(hidden_units=list(cfg.hidden)),
        critic_encoder_factory=VectorEncoderFactory(hidden_units=list(cfg.hidden)),
        action_scaler=MinMaxActionScaler(minimum=np.array([F.ACTION_LOW]), maximum=np.array([F.ACTION_HIGH])),
    )
    algo = config.create(device="cpu:0")
    algo.build_with_dataset(dataset)
    return algo, dataset


def d3rlpy_bcq(arrays: dict[str, np.ndarray], cfg: BCQConfig):
    """d3rlpy's BCQ with our config on its BCQConfig fields (as `d3rlpy_crr`): the same rates,
    γ, τ, λ, sampled actions and perturbation range (its `action_flexibility` is our Φ on actions
    scaled to [−1, 1]), twin critics, the actor updated every step, our 2 × `hidden` networks."""
    import d3rlpy
    from d3rlpy.algos import BCQConfig as D3BCQConfig
    from d3rlpy.models.encoders import VectorEncoderFactory
    from d3rlpy.preprocessing import MinMaxActionScaler

    _quiet_d3rlpy()
    dataset = d3rlpy.dataset.MDPDataset(arrays["observations"], arrays["actions"], arrays["rewards"],
                                        arrays["terminals"], timeouts=arrays["timeouts"])
    enc = VectorEncoderFactory(hidden_units=list(cfg.hidden))
    config = D3BCQConfig(
        actor_learning_rate=cfg.actor_lr, critic_learning_rate=cfg.critic_lr, imitator_learning_rate=cfg.imitator_lr,
        batch_size=cfg.batch_size, gamma=cfg.gamma, tau=cfg.tau, n_critics=2, update_actor_interval=1,
        lam=cfg.lam, n_action_samples=cfg.n_action_samples, action_flexibility=cfg.max_perturbation,
        rl_start_step=0, beta=cfg.kl_weight, actor_encoder_factory=enc, critic_encoder_factory=enc,
        imitator_encoder_factory=enc,
        action_scaler=MinMaxActionScaler(minimum=np.array([F.ACTION_LOW]), maximum=np.array([F.ACTION_HIGH])),
    )
    algo = config.create(device="cpu:0")
    algo.build_with_dataset(dataset)
    return algo, dataset


def _quiet_d3rlpy() -> None:
    import structlog

    # d3rlpy logs each build step to stdout; keep stdout for the JSON result.
    structlog.configure(wrapper_class=structlog.make_filtering_bound_logger(logging.WARNING),
                        logger_factory=structlog.PrintLoggerFactory(sys.stderr))


#: What `bench_train --algo` can time: our class and config, d3rlpy's builder.
ALGOS = {"crr": (CRR, CRRConfig, d3rlpy_crr), "bcq": (BCQ, BCQConfig, d3rlpy_bcq)}


def seed_step_gflop(cls, cfg, data: TensorData) -> float:
    """GFLOP of matmuls in one seed's gradient step: one `fit` step of a fresh fp32 `cls` under torch's
    FlopCounterMode, over its members. The same in either precision (the same networks and passes;
    the oneDNN fused bf16 op, which the counter does not know, is not on the fp32 path)."""
    model = cls(cfg, data.inputs, precision="fp32")
    with FlopCounterMode(display=False) as counter:
        model.fit(data, 1, log_every=10 ** 9)
    return counter.get_total_flops() / len(cfg.seeds) / 1e9


def d3rlpy_step_gflop(algo, dataset, batch_size: int) -> float:
    """GFLOP of matmuls in one of d3rlpy's `update`s, counted as `seed_step_gflop` counts ours."""
    batch = dataset.sample_transition_batch(batch_size)
    with FlopCounterMode(display=False) as counter:
        algo.update(batch)
    return counter.get_total_flops() / 1e9


def matmul_operands(precision: str, members: int, rows: int, hidden: tuple[int, ...]):
    """The update's largest matmul, as a `bmm`'s operands: the critics' (2 per seed) hidden layer
    over a batch, (members, rows, h_in) × (members, h_in, h_out), in `precision`'s dtype."""
    dtype = torch.bfloat16 if precision == "bf16" else torch.float32
    g = torch.Generator().manual_seed(0)
    h_in, h_out = hidden[0], hidden[-1]
    return (torch.randn((members, rows, h_in), generator=g).to(dtype),
            torch.randn((members, h_in, h_out), generator=g).to(dtype))


def _matmul_turn(x: torch.Tensor, w: torch.Tensor, calls: int = 20) -> float:
    """GFLOP/s of `calls` bmm(x, w) after one untimed call."""
    torch.bmm(x, w)
    t0 = time.perf_counter()
    for _ in range(calls):
        torch.bmm(x, w)
    return 2 * x.shape[0] * x.shape[1] * x.shape[2] * w.shape[2] * calls / (time.perf_counter() - t0) / 1e9


def near_hardware(seed_steps_per_s: float, gflop: float, matmul_gflops: float, d3rlpy_steps_per_s: float | None) -> dict:
    """What a seed-steps/s figure is against this CPU's matmul speed (the module docstring)."""
    ceiling = matmul_gflops / gflop
    return {"matmul_gflops": _sig(matmul_gflops), "achieved_gflops": _sig(seed_steps_per_s * gflop),
            "hardware_fraction": round(seed_steps_per_s * gflop / matmul_gflops, 3),
            "ceiling_seed_steps_per_s": _sig(ceiling),
            "ceiling_ratio": round(ceiling / d3rlpy_steps_per_s, 2) if d3rlpy_steps_per_s else None}


def _sig(x: float, digits: int = 4) -> float:
    """`x` to `digits` significant digits: figures from a tiny test run to a full one."""
    return float(f"{x:.{digits}g}")


def _best_rate(best: dict[str, float], name: str, steps: int, run) -> None:
    t0 = time.perf_counter()
    run()
    best[name] = max(best.get(name, 0.0), steps / (time.perf_counter() - t0))


def bench_train(algo: str = "crr", seeds: int = 5, steps: int = 20, repeats: int = 5, batch_size: int = 256,
                hidden: tuple[int, ...] = (256, 256), transitions: int = 30_000, d3rlpy: bool | None = None) -> dict:
    """Our `algo` (`seeds` members as one ensemble, in fp32 and in the default precision) and d3rlpy's, `steps`
    gradient steps per turn, best of `repeats` interleaved turns each. Counted honestly: an
    ensemble step is `seeds` seed-steps (one gradient step of each member), d3rlpy trains one
    model, so its steps are seed-steps; `ratio` compares seed-steps/s at our default precision.
    `d3rlpy`: None runs it when installed, True requires it, False leaves it out. bf16 is timed
    where it is the default (bf16 in hardware, or ILSG_PRECISION); elsewhere it is emulated, many
    times slower than fp32, and its entry says why it was left out. Each timed precision also gets
    `near_hardware`'s figures, the kernel timed in the same turns."""
    if algo not in ALGOS:
        raise ValueError(f"no training benchmark for {algo!r}; known: {', '.join(ALGOS)}")
    cls, config_class, d3_builder = ALGOS[algo]
    missing = d3rlpy_missing()
    if d3rlpy and missing:
        raise RuntimeError(missing)
    run_d3 = d3rlpy is not False and missing is None
    arrays = standardise(bench_data(transitions))
    data = tensor_data(arrays)
    cfg = config_class(seeds=tuple(range(seeds)), batch_size=batch_size, hidden=tuple(hidden))
    default = precision_for(cls)
    ours = {p: cls(cfg, data.inputs, precision=p) for p in cls.precisions if p in ("fp32", default)}
    gflop = seed_step_gflop(cls, cfg, data)
    operands = {p: matmul_operands(p, 2 * seeds, batch_size, tuple(hidden)) for p in ours}
    warmup = max(3, steps // 4)
    for model in ours.values():
        model.fit(data, warmup, log_every=10 ** 9)
    if run_d3:
        d3, dataset = d3_builder(arrays, cfg)
        for _ in range(warmup):
            d3.update(dataset.sample_transition_batch(batch_size))
        d3_gflop = d3rlpy_step_gflop(d3, dataset, batch_size)

        def d3_loop():  # what d3rlpy's `fitter` does per step, less its logger
            for _ in range(steps):
                d3.update(dataset.sample_transition_batch(batch_size))

    best: dict[str, float] = {}
    for _ in range(repeats):
        for name, model in ours.items():
            _best_rate(best, name, steps, lambda: model.fit(data, steps, log_every=10 ** 9))
        if run_d3:
            _best_rate(best, "d3rlpy", steps, d3_loop)
        for p, (x, w) in operands.items():
            best[f"matmul_{p}"] = max(best.get(f"matmul_{p}", 0.0), _matmul_turn(x, w))
    d3_rate = best["d3rlpy"] if run_d3 else None
    by_precision = {p: {"ensemble_steps_per_s": round(best[p], 1), "seed_steps_per_s": round(best[p] * seeds, 1),
                        "ratio": round(best[p] * seeds / best["d3rlpy"], 2) if run_d3 else None,
                        **near_hardware(best[p] * seeds, gflop, best[f"matmul_{p}"], d3_rate)} for p in ours}
    for p in cls.precisions:
        if p not in ours:  # bf16 where it is not the default: say which of the two reasons holds
            why = (f"{PRECISION_ENV}={default} pins the default" if native_bf16("cpu") else
                   f"this CPU has no {p} in hardware (emulated, many times slower than fp32)")
            by_precision[p] = {**dict.fromkeys(next(iter(by_precision.values()))),
                               "skipped": f"not timed: {why}; {PRECISION_ENV}={p} times it"}
    out = {"algo": algo, "precision": default, **{k: by_precision[default][k] for k in
                                                  ("seed_steps_per_s", "ensemble_steps_per_s", "ratio")},
           "d3rlpy_steps_per_s": round(best["d3rlpy"], 1) if run_d3 else None, "goal_ratio": GOAL_RATIO,
           "gflop_per_seed_step": _sig(gflop, 6), "d3rlpy_gflop_per_step": _sig(d3_gflop, 6) if run_d3 else None,
           **{k: by_precision[default][k] for k in ("hardware_fraction", "ceiling_ratio")},
           "by_precision": by_precision, "seeds": seeds, "batch_size": batch_size, "hidden": list(hidden),
           "steps": steps, "repeats": repeats, "transitions": transitions, **machine(), "d3rlpy": None,
           "d3rlpy_skipped": None if run_d3 else (missing or "left out (d3rlpy=False)")}
    if run_d3:
        from importlib.metadata import version

        out["d3rlpy"] = version("d3rlpy")
    return out


def bench_tune(trials: int = 16, seeds: int = 2, steps: int = 50, transitions: int = 30_000,
               hidden: tuple[int, ...] = (256, 256), precision: str | None = None, seed: int = 0) -> dict:
    """One tuning generation's training: `trials` trials of the paper's search space (asked from
    a TPE study as `models.tuning` asks them), `seeds` seeds each, `steps` gradient steps, trained
    as the tuner does (one ensemble per batch size, a learning rate, γ and β per member) against
    the same trials one after another (each its own CRR of `seeds` members) in the same process.
    Training only: the SUMO evaluations between rungs run apart (`pipelines.evaluation`)."""
    import optuna

    from models.tuning import _by_batch_size, group_ensemble

    precision = precision or default_precision()
    data = tensor_data(standardise(bench_data(transitions)))
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(direction="maximize", sampler=optuna.samplers.TPESampler(seed=seed))
    groups = _by_batch_size([study.ask() for _ in range(trials)])
    base = CRRConfig(hidden=tuple(hidden))

    def together():
        for batch_size, group in groups.items():
            config, params = group_ensemble(group, batch_size, seeds, base)
            CRR(config, data.inputs, member_params=params, precision=precision).fit(data, steps, log_every=10 ** 9)

    def one_by_one():
        for group in groups.values():
            for _, p in group:
                CRR(dataclasses.replace(base, seeds=tuple(range(seeds)), **p), data.inputs,
                    precision=precision).fit(data, steps, log_every=10 ** 9)

    times = {}
    for name, run in (("sequential", one_by_one), ("ensemble", together)):
        t0 = time.perf_counter()
        run()
        times[name] = time.perf_counter() - t0
    per_hour = {k: round(trials / v * 3600, 1) for k, v in times.items()}
    return {"trials": trials, "seeds": seeds, "steps": steps, "precision": precision,
            "batch_size_groups": {str(b): len(g) for b, g in sorted(groups.items())},
            "ensemble_trials_per_hour": per_hour["ensemble"], "sequential_trials_per_hour": per_hour["sequential"],
            "ratio": round(per_hour["ensemble"] / per_hour["sequential"], 2),
            "ensemble_s": round(times["ensemble"], 2), "sequential_s": round(times["sequential"], 2),
            "hidden": list(hidden), **machine()}


if __name__ == "__main__":  # python -m models.training_speed: the `make bench` figures without the CLI
    import json

    print(json.dumps(bench_train()))
