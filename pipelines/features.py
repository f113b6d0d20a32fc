"""The MDP state: names, order, units and the defaults for missing information.

One definition, used both when the MDP is built from drone trajectories and when a
controller observes SUMO, so that training and deployment cannot disagree (DESIGN.md
"MDP transitions", the paper's section 4.4).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Feature:
    name: str
    unit: str
    meaning: str


#: The state vector s, in this order.
STATE: tuple[Feature, ...] = (
    Feature("d", "m", "distance from the front bumper to the stop line along the travel direction, positive before it"),
    Feature("v", "m/s", "speed"),
    Feature("t_cur", "s", "time left in the current signal state"),
    Feature("t_next", "s", "time to the start of the next green; 0 during green"),
    Feature("p_cur", "1", "1 during green, 0 during yellow or red"),
    Feature("dd", "m", "bumper-to-bumper gap to the leader"),
    Feature("dv", "m/s", "leader speed minus ego speed"),
    Feature("da", "m/s^2", "leader acceleration minus ego acceleration"),
)
STATE_NAMES: tuple[str, ...] = tuple(f.name for f in STATE)
NEXT_SUFFIX = "_next"
NEXT_STATE_NAMES: tuple[str, ...] = tuple(n + NEXT_SUFFIX for n in STATE_NAMES)

LEADER_FEATURES = ("dd", "dv", "da")
RELATIVE_MOTION_FEATURES = ("dv", "da")
SPAT_FEATURES = ("t_cur", "t_next", "p_cur")

#: No leader (or V2V lost): a gap far beyond any sensing range, no relative motion (paper §3.2).
NO_LEADER = {"dd": 1000.0, "dv": 0.0, "da": 0.0}
#: SPaT unavailable (V2I lost), the paper's §5.4.2 defaults.
NO_SPAT = {"t_cur": 0.0, "t_next": 0.0, "p_cur": 0.0}

#: Action: longitudinal acceleration (m/s^2), bounded by the IDM's comfortable deceleration and
#: maximum acceleration (paper Table 2).
ACTION_LOW = -4.5
ACTION_HIGH = 2.6
#: Decision interval (s): the MDP's 2 Hz grid and the SUMO step (paper §3.2).
STEP_S = 0.5
#: Bounds that hold every state a SUMO scenario can produce, in `STATE` order: the gym
#: environment's observation space, and an online policy's support when it has no dataset.
OBSERVATION_LOW = (-50.0, 0.0, 0.0, 0.0, 0.0, -20.0, -40.0, -30.0)
OBSERVATION_HIGH = (500.0, 30.0, 200.0, 200.0, 1.0, 1000.0, 40.0, 30.0)


def state_features(relative_motion: bool = True, spat: bool = True) -> tuple[str, ...]:
    """The state columns a policy sees; the ablations (paper §5.4.1) remove groups of them."""
    drop = set()
    if not relative_motion:
        drop |= set(RELATIVE_MOTION_FEATURES)
    if not spat:
        drop |= set(SPAT_FEATURES)
    return tuple(n for n in STATE_NAMES if n not in drop)


def clip_action(a):
    return np.clip(a, ACTION_LOW, ACTION_HIGH)


def leader_features(has_leader, gap, v_ego, v_leader, a_ego, a_leader):
    """(dd, dv, da), with the no-leader defaults wherever `has_leader` is false. Works on arrays."""
    has = np.asarray(has_leader, dtype=bool)
    dd = np.where(has, gap, NO_LEADER["dd"])
    dv = np.where(has, np.asarray(v_leader, dtype=float) - v_ego, NO_LEADER["dv"])
    da = np.where(has, np.asarray(a_leader, dtype=float) - a_ego, NO_LEADER["da"])
    return dd.astype(float), dv.astype(float), da.astype(float)


def spat_features(state, t_end, t_next_green, t):
    """(t_cur, t_next, p_cur) from the current state letter ('G', 'Y', 'R'), its end time and the
    next green start (all seconds, same clock as t). Works on arrays."""
    green = np.asarray(state) == "G"
    t_cur = np.asarray(t_end, dtype=float) - t
    t_next = np.where(green, 0.0, np.asarray(t_next_green, dtype=float) - t)
    return t_cur, t_next, green.astype(float)
