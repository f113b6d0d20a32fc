"""The training benchmark: CRR gradient steps per second per seed, our seeds trained as one
ensemble next to d3rlpy 2.8.1's CRR on the same data, network sizes and batch, in the same run.

Both sides are timed as their training loops run them, minus logging: ours is `Algorithm.fit`
(batches gathered on the device a chunk at a time, one `update` per step); d3rlpy's is what its
`fitter` does per step, `sample_transition_batch` then `update`. The sides take turns, best of
`repeats` each, because this machine's speed wanders with its neighbours' load (STACK-NOTES):
compare figures within one run only. d3rlpy is the optional `bench` extra, never imported
elsewhere; without it the d3rlpy figures are None and `d3rlpy_skipped` says why.
"""

from __future__ import annotations

import importlib.util
import logging
import sys
import time

import numpy as np
import torch

from models.crr import CRR, CRRConfig
from models.data import TensorData
from models.inputs import NetworkInput
from pipelines import features as F

D3RLPY_VERSION = "2.8.1"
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
    import structlog
    from d3rlpy.algos import CRRConfig as D3CRRConfig
    from d3rlpy.models.encoders import VectorEncoderFactory
    from d3rlpy.preprocessing import MinMaxActionScaler

    # d3rlpy logs each build step to stdout; keep stdout for the JSON result.
    structlog.configure(wrapper_class=structlog.make_filtering_bound_logger(logging.WARNING),
                        logger_factory=structlog.PrintLoggerFactory(sys.stderr))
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


def _best_rate(best: dict[str, float], name: str, steps: int, run) -> None:
    t0 = time.perf_counter()
    run()
    best[name] = max(best.get(name, 0.0), steps / (time.perf_counter() - t0))


def bench_train(seeds: int = 5, steps: int = 20, repeats: int = 5, batch_size: int = 256,
                hidden: tuple[int, ...] = (256, 256), transitions: int = 30_000, bf16: bool = True,
                d3rlpy: bool | None = None) -> dict:
    """Our CRR (`seeds` members, fp32 and, with `bf16`, bfloat16 autocast) and d3rlpy's, `steps`
    gradient steps per turn, best of `repeats` interleaved turns each. `d3rlpy`: None runs it when
    installed, True requires it, False leaves it out."""
    missing = d3rlpy_missing()
    if d3rlpy and missing:
        raise RuntimeError(missing)
    run_d3 = d3rlpy is not False and missing is None
    arrays = standardise(bench_data(transitions))
    data = tensor_data(arrays)
    cfg = CRRConfig(seeds=tuple(range(seeds)), batch_size=batch_size, hidden=tuple(hidden))
    ours = {"fp32": CRR(cfg, data.inputs)}
    if bf16:
        ours["bf16"] = CRR(cfg, data.inputs, precision="bf16")
    warmup = max(3, steps // 4)
    for model in ours.values():
        model.fit(data, warmup, log_every=10 ** 9)
    if run_d3:
        algo, dataset = d3rlpy_crr(arrays, cfg)
        batches = [dataset.sample_transition_batch(batch_size) for _ in range(steps)]
        for batch in batches[:warmup]:
            algo.update(batch)

        def d3_loop():  # what d3rlpy's `fitter` does per step, less its logger
            for _ in range(steps):
                algo.update(dataset.sample_transition_batch(batch_size))

        def d3_update():
            for batch in batches:
                algo.update(batch)

    best: dict[str, float] = {}
    for _ in range(repeats):
        for name, model in ours.items():
            _best_rate(best, name, steps, lambda: model.fit(data, steps, log_every=10 ** 9))
        if run_d3:
            _best_rate(best, "d3rlpy", steps, d3_loop)
            _best_rate(best, "d3rlpy_update", steps, d3_update)
    per_seed = best["fp32"] * seeds
    out = {"steps_per_s_per_seed": round(per_seed, 1), "seeds": seeds, "batch_size": batch_size,
           "hidden": list(hidden), "d3rlpy_steps_per_s": None, "ratio": None,
           "bf16_steps_per_s_per_seed": round(best["bf16"] * seeds, 1) if bf16 else None, "bf16_ratio": None,
           "d3rlpy_update_steps_per_s": None, "steps": steps, "repeats": repeats, "transitions": transitions,
           "threads": torch.get_num_threads(), "torch": torch.__version__, "d3rlpy": None,
           "d3rlpy_skipped": None if run_d3 else (missing or "left out (d3rlpy=False)")}
    if run_d3:
        from importlib.metadata import version

        d3 = best["d3rlpy"]
        out.update(d3rlpy_steps_per_s=round(d3, 1), ratio=round(per_seed / d3, 2),
                   d3rlpy_update_steps_per_s=round(best["d3rlpy_update"], 1), d3rlpy=version("d3rlpy"))
        if bf16:
            out["bf16_ratio"] = round(best["bf16"] * seeds / d3, 2)
    return out


if __name__ == "__main__":  # python -m models.training_speed: the `make bench` figures without the CLI
    import json

    print(json.dumps(bench_train()))

