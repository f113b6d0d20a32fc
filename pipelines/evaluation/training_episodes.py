"""Short SUMO episodes for a policy during training and tuning (the paper's Fig. 5 quantities):
average return, TTC and jerk per ensemble member, through the gymnasium environment — with the
ego handed over where the policy's data begins (its support's control zone), and the zone travel
time and the share of episodes that reach the stop line beside them, so that a curve shows a
policy that stops driving. `curve_evaluator` is what training and tuning are given
(`models.training.Evaluate`): `models` itself never starts a simulation."""

from __future__ import annotations

import atexit
import io
import multiprocessing as mp
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import torch

from pipelines import features as F
from pipelines.simulation.gym_env import SpeedGuidanceEnv
from pipelines.metrics import TTC_CAP_S
from pipelines.simulation.scenario import ScenarioConfig
from pipelines.sites import get_site
from pipelines.support import zone_start_m
from pipelines.worker_process import start_worker


def training_scenario(inputs, site: str | None = None) -> ScenarioConfig:
    """The environment's scenario for a model's encoding (`model.inputs`): HDV traffic, the control
    zone of its support."""
    return ScenarioConfig(mpr=0.0, duration_s=3600.0, zone_start_m=zone_start_m(get_site(site), inputs.support))


#: The seed of the first evaluation episode: the same traffic for every member, epoch and trial.
CURVE_SEED = 123


class CurveEvaluator:
    """model → per-member rows (`policy_returns`): the evaluation after each epoch of training or
    tuning. With `workers` > 1 the members' episodes run in that many worker processes (libsumo
    holds one simulation per process), kept for the evaluator's life so that an epoch does not pay
    their start again; `close()` (or the interpreter's exit) ends them. The rows are the same
    whatever `workers` is: every episode has its own seed and its own simulation either way."""

    def __init__(self, episodes: int, home: str | None = None, seed: int = CURVE_SEED, site: str | None = None,
                 workers: int = 1):
        self.episodes, self.home, self.seed, self.site, self.workers = episodes, home, seed, site, workers
        self._pool: ProcessPoolExecutor | None = None

    def __call__(self, model) -> list[dict]:
        scenario = training_scenario(model.inputs, self.site)
        if self.workers <= 1 or model.members * self.episodes <= 1:
            return policy_returns(model, self.episodes, self.seed, home=self.home, scenario=scenario)
        if self._pool is None:
            self._pool = ProcessPoolExecutor(max_workers=self.workers, mp_context=mp.get_context("spawn"),
                                             initializer=start_worker)
            atexit.register(self.close)
        payloads = [_payload(model.member_model([m])) for m in range(model.members)]
        futures = [[self._pool.submit(_member_episodes, payloads[m], [self.seed + ep], self.home, scenario)
                    for ep in range(self.episodes)] for m in range(model.members)]
        return [_summary(m, [ep for f in fs for ep in f.result()]) for m, fs in enumerate(futures)]

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(cancel_futures=True)
            self._pool = None


def curve_evaluator(episodes: int, home: str | None = None, seed: int = CURVE_SEED, site: str | None = None,
                    workers: int = 1) -> CurveEvaluator:
    """The evaluation training and tuning are given (`models.training.Evaluate`)."""
    return CurveEvaluator(episodes, home, seed, site, workers)


def _payload(model) -> bytes:
    buf = io.BytesIO()
    torch.save(model.payload(), buf)
    return buf.getvalue()


def _member_episodes(payload: bytes, seeds: list[int], home: str | None, scenario: ScenarioConfig) -> list[dict]:
    """Worker: the episodes of one member (a checkpoint's bytes) with the given seeds."""
    from models import algorithm_class
    from models.algorithm import read_checkpoint

    data = read_checkpoint(io.BytesIO(payload))
    model = algorithm_class(data["algorithm"]).from_payload(data, "<curve evaluation>")
    env = SpeedGuidanceEnv(scenario=scenario, home=home, max_steps=MAX_STEPS)
    try:
        return [_episode(env, model, 0, s, scenario) for s in seeds]
    finally:
        env.close()


#: An evaluation episode's decision steps at most (120 s at 2 Hz): a policy that creeps is cut.
MAX_STEPS = 240


def _episode(env: SpeedGuidanceEnv, model, member: int, seed: int, scenario: ScenarioConfig) -> dict:
    """One episode of one member: its return, TTCs and |jerk|s per step, whether it reached the line."""
    columns = [F.STATE_NAMES.index(f) for f in model.features]  # observation → the model's state
    obs, _ = env.reset(seed=seed)  # the same traffic for every member
    total, done, steps, term, ttcs, jerks = 0.0, False, 0, False, [], []
    while not done:
        a = model.act(obs[None, :][:, columns], member=member)
        obs, r, term, trunc, info = env.step(np.asarray(a, dtype=np.float32))
        total += r
        steps += 1
        if info["ttc"] is not None:
            ttcs.append(min(info["ttc"], TTC_CAP_S))
        jerks.append(abs(info["jerk"]))
        done = term or trunc
    return {"return": total, "ttcs": ttcs, "jerks": jerks, "reached": bool(term), "time": steps * scenario.step_s}


def _summary(member: int, episodes: list[dict]) -> dict:
    ttcs = [t for e in episodes for t in e["ttcs"]]
    return {"member": member, "return": float(np.mean([e["return"] for e in episodes])),
            "ttc_mean": float(np.mean(ttcs)) if ttcs else None,
            "jerk_mean": float(np.mean([j for e in episodes for j in e["jerks"]])),
            "reached_share": float(np.mean([e["reached"] for e in episodes])),
            "travel_time_mean": float(np.mean([e["time"] for e in episodes]))}


def policy_returns(model, episodes: int, seed: int, home: str | None = None,
                   scenario: ScenarioConfig | None = None, max_steps: int = MAX_STEPS) -> list[dict]:
    """For each member: mean return, mean TTC (where defined), mean |jerk|, the share of episodes
    that reach the stop line and the mean zone travel time (an episode cut at `max_steps` counts
    with its length, a lower bound) over `episodes` episodes, in this process."""
    scenario = scenario or training_scenario(model.inputs)
    env = SpeedGuidanceEnv(scenario=scenario, home=home, max_steps=max_steps)
    try:
        return [_summary(m, [_episode(env, model, m, seed + ep, scenario) for ep in range(episodes)])
                for m in range(model.members)]
    finally:
        env.close()
