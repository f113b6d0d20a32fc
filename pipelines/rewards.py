"""The reward and its parts (DESIGN.md "MDP transitions", the paper's §4.4.3), in one module.

r = w1·r_e + w2·r_u + w3·r_s + r_slow, with
- r_e: distance travelled in the step (m);
- r_u: −(|jerk| − 4) when |jerk| > 4 m/s³, else 0 (comfort);
- r_s: 100·ln(TTC / 2) when 0 < TTC < 2 s, else 0 (safety; TTC at t+1);
- r_slow: −5 when v < 0.5 m/s (keeps the vehicle from idling).
The MDP builder and the SUMO environment both call these functions.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np


#: Closing speeds below this (m/s) are rounding noise between equal speeds, not a conflict.
CLOSING_EPS_MPS = 1e-6


def paper_weights(weight1: float, weight2: float) -> dict[str, float]:
    """The paper's §5.4.1 weights as RewardConfig's: weight1 (safety and comfort) scales the TTC
    and jerk terms (w3, w2), weight2 (efficiency) the distance term (w1)."""
    return {"w1": weight2, "w2": weight1, "w3": weight1}


@dataclass(frozen=True)
class RewardConfig:
    """Weights and thresholds of the reward; `jerk_term`/`slow_penalty_term` off are the Jerk−/SlowPen− ablations."""

    #: Weight of the distance term r_e (the paper's "weight2": efficiency).
    w1: float = 1.0
    #: Weight of the jerk term r_u (with w3, the paper's "weight1": comfort and safety).
    w2: float = 1.0
    #: Weight of the TTC term r_s.
    w3: float = 1.0
    #: Jerk beyond which discomfort is penalised (m/s³).
    jerk_threshold: float = 4.0
    #: TTC below which the safety term applies (s).
    ttc_threshold: float = 2.0
    #: Scale of the safety term.
    ttc_scale: float = 100.0
    #: Speed below which the low-speed penalty applies (m/s).
    slow_speed: float = 0.5
    #: The low-speed penalty.
    slow_penalty: float = -5.0
    #: Include r_u in r (False: the Jerk− ablation).
    jerk_term: bool = True
    #: Include r_slow in r (False: the SlowPen− ablation).
    slow_penalty_term: bool = True

    def as_dict(self) -> dict:
        return asdict(self)


def time_to_collision(has_leader, gap, v_ego, v_leader):
    """gap / (v_ego − v_leader) while closing on a leader, else NaN (no conflict)."""
    has = np.asarray(has_leader, dtype=bool)
    closing = np.asarray(v_ego, dtype=float) - np.asarray(v_leader, dtype=float)
    ok = has & (closing > CLOSING_EPS_MPS)
    with np.errstate(divide="ignore", invalid="ignore"):
        ttc = np.where(ok, np.asarray(gap, dtype=float) / np.where(ok, closing, 1.0), np.nan)
    return ttc


def reward_parts(progress_m, jerk, ttc, v, cfg: RewardConfig) -> dict[str, np.ndarray]:
    """The four reward parts, each unweighted (NaN TTC means no conflict)."""
    jerk = np.abs(np.asarray(jerk, dtype=float))
    ttc = np.asarray(ttc, dtype=float)
    r_u = np.where(jerk > cfg.jerk_threshold, -(jerk - cfg.jerk_threshold), 0.0)
    risky = np.isfinite(ttc) & (ttc > 0) & (ttc < cfg.ttc_threshold)
    with np.errstate(divide="ignore", invalid="ignore"):
        r_s = np.where(risky, cfg.ttc_scale * np.log(np.where(risky, ttc, 1.0) / cfg.ttc_threshold), 0.0)
    r_slow = np.where(np.asarray(v, dtype=float) < cfg.slow_speed, cfg.slow_penalty, 0.0)
    return {"r_e": np.asarray(progress_m, dtype=float), "r_u": r_u, "r_s": r_s, "r_slow": r_slow}


def total_reward(parts: dict[str, np.ndarray], cfg: RewardConfig) -> np.ndarray:
    r = cfg.w1 * parts["r_e"] + cfg.w3 * parts["r_s"]
    if cfg.jerk_term:
        r = r + cfg.w2 * parts["r_u"]
    if cfg.slow_penalty_term:
        r = r + parts["r_slow"]
    return r
