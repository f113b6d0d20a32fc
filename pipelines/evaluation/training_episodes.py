"""Short SUMO episodes for a policy during training and tuning (the paper's Fig. 5 quantities):
average return, TTC and jerk per ensemble member, through the gymnasium environment — with the
ego handed over where the policy's data begins (its support's control zone), and the zone travel
time and the share of episodes that reach the stop line beside them, so that a curve shows a
policy that stops driving. `curve_evaluator` is what training and tuning are given
(`models.training.Evaluate`): `models` itself never starts a simulation."""

from __future__ import annotations

import numpy as np

from pipelines import features as F
from pipelines.simulation.gym_env import SpeedGuidanceEnv
from pipelines.metrics import TTC_CAP_S
from pipelines.simulation.scenario import ScenarioConfig
from pipelines.sites import get_site
from pipelines.support import zone_start_m


def training_scenario(model, site: str | None = None) -> ScenarioConfig:
    """The environment's scenario for a model: HDV traffic, the control zone of its support."""
    return ScenarioConfig(mpr=0.0, duration_s=3600.0, zone_start_m=zone_start_m(get_site(site), model.inputs.support))


#: The seed of the first evaluation episode: the same traffic for every member, epoch and trial.
CURVE_SEED = 123


def curve_evaluator(episodes: int, home: str | None = None, seed: int = CURVE_SEED, site: str | None = None):
    """model → per-member rows (`policy_returns`): the evaluation after each epoch of training or tuning."""
    def evaluate(model) -> list[dict]:
        return policy_returns(model, episodes, seed, home=home, scenario=training_scenario(model, site))

    return evaluate


def policy_returns(model, episodes: int, seed: int, home: str | None = None,
                   scenario: ScenarioConfig | None = None, max_steps: int = 240) -> list[dict]:
    """For each member: mean return, mean TTC (where defined), mean |jerk|, the share of episodes
    that reach the stop line and the mean zone travel time (an episode cut at `max_steps` counts
    with its length, a lower bound) over `episodes` episodes."""
    scenario = scenario or training_scenario(model)
    env = SpeedGuidanceEnv(scenario=scenario, home=home, max_steps=max_steps)
    columns = [F.STATE_NAMES.index(f) for f in model.features]  # observation → the model's state, once
    out = []
    try:
        for member in range(model.members):
            returns, ttcs, jerks, reached, times = [], [], [], [], []
            for ep in range(episodes):
                obs, _ = env.reset(seed=seed + ep)  # the same traffic for every member
                total, done, steps, term = 0.0, False, 0, False
                while not done:
                    state = obs[None, :][:, columns]
                    a = model.act(state, member=member)
                    obs, r, term, trunc, info = env.step(np.asarray(a, dtype=np.float32))
                    total += r
                    steps += 1
                    if info["ttc"] is not None:
                        ttcs.append(min(info["ttc"], TTC_CAP_S))
                    jerks.append(abs(info["jerk"]))
                    done = term or trunc
                returns.append(total)
                reached.append(bool(term))
                times.append(steps * scenario.step_s)
            out.append({"member": member, "return": float(np.mean(returns)),
                        "ttc_mean": float(np.mean(ttcs)) if ttcs else None, "jerk_mean": float(np.mean(jerks)),
                        "reached_share": float(np.mean(reached)), "travel_time_mean": float(np.mean(times))})
    finally:
        env.close()
    return out
