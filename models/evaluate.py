"""Short SUMO episodes for a policy during training and tuning (the paper's Fig. 5 quantities):
average return, TTC and jerk per ensemble member, through the gymnasium environment."""

from __future__ import annotations

import numpy as np

from pipelines import features as F
from pipelines.gym_env import SpeedGuidanceEnv
from pipelines.scenario import ScenarioConfig


def policy_returns(model, episodes: int, seed: int, home: str | None = None,
                   scenario: ScenarioConfig = ScenarioConfig(mpr=0.0, duration_s=3600.0),
                   max_steps: int = 240) -> list[dict]:
    """For each member: mean return, mean TTC (where defined) and mean |jerk| over `episodes`."""
    env = SpeedGuidanceEnv(scenario=scenario, home=home, max_steps=max_steps)
    columns = [F.STATE_NAMES.index(f) for f in model.features]  # observation → the model's state, once
    out = []
    try:
        for member in range(model.members):
            returns, ttcs, jerks = [], [], []
            for ep in range(episodes):
                obs, _ = env.reset(seed=seed + ep)  # the same traffic for every member
                total, done = 0.0, False
                while not done:
                    state = obs[None, :][:, columns]
                    a = model.act(state, member=member)
                    obs, r, term, trunc, info = env.step(np.asarray(a, dtype=np.float32))
                    total += r
                    if info["ttc"] is not None:
                        ttcs.append(min(info["ttc"], 30.0))
                    jerks.append(abs(info["jerk"]))
                    done = term or trunc
                returns.append(total)
            out.append({"member": member, "return": float(np.mean(returns)),
                        "ttc_mean": float(np.mean(ttcs)) if ttcs else None, "jerk_mean": float(np.mean(jerks))})
    finally:
        env.close()
    return out
