"""University Blvd @ Alafaya Trail, Orlando FL: the paper's site (its section 3 and 5.1).

Alafaya Trail runs north-south, University Blvd east-west. Every approach has a right-turn
lane, three through lanes and a protected left-turn lane; exits have three lanes. The study
approach is southbound Alafaya Trail (SUMO edge `N2C`, 400 m long). The fixed-time program
(`sumo/university_alafaya/site.tll.xml`) has a 90 s cycle: southbound through 31 s green,
4 s yellow, 55 s red. Numbers that SUMO also knows (stop line, link indices) are checked
against the built network by the tests.
"""

from __future__ import annotations

from pipelines.sites import ApproachLane, CitySimFrame, Movement, SignalGroup, Site

_APPROACHES = ("N2C", "E2C", "S2C", "W2C")  # southbound, westbound, northbound, eastbound
_EXITS = ("C2S", "C2W", "C2N", "C2E")
_MOVES = ("right", "through", "through", "through", "left")


def _lanes() -> tuple[ApproachLane, ...]:
    # CitySim laneIds: approach k (0..3) lanes 10k+1 .. 10k+5 from the right; exits 41.. 73;
    # 0 inside the intersection box (SUMO internal lanes).
    lanes = []
    for k, edge in enumerate(_APPROACHES):
        for i, move in enumerate(_MOVES):
            lanes.append(ApproachLane(f"{edge}_{i}", 10 * k + i + 1, move))
    for k, edge in enumerate(_EXITS):
        for i in range(3):
            lanes.append(ApproachLane(f"{edge}_{i}", 40 + 10 * k + i + 1, "exit"))
    return tuple(lanes)


def _movements() -> tuple[Movement, ...]:
    right_of = {"N2C": "C2W", "E2C": "C2N", "S2C": "C2E", "W2C": "C2S"}
    through_of = {"N2C": "C2S", "E2C": "C2W", "S2C": "C2N", "W2C": "C2E"}
    left_of = {"N2C": "C2E", "E2C": "C2S", "S2C": "C2W", "W2C": "C2N"}
    out = []
    for a in _APPROACHES:
        out += [
            Movement(a, right_of[a], "right", 0.12),
            Movement(a, through_of[a], "through", 0.78),
            Movement(a, left_of[a], "left", 0.10),
        ]
    return tuple(out)


SITE = Site(
    name="university_alafaya",
    title="University Blvd @ Alafaya Trail, Orlando FL",
    tls_id="C",
    speed_limit_mps=14.0,
    cycle_s=90.0,
    frame=CitySimFrame(
        # Field of view: 260 m east-west by 390 m north-south, more of the study approach.
        origin_m=(-130.0, 230.0),
        ft_per_px=0.25,
        width_px=3412,
        height_px=5118,
        geo_ref=(28.59747, -81.20771),
    ),
    lanes=_lanes(),
    signal_groups=(
        SignalGroup("SBT", "southbound through and right", (0, 1, 2, 3)),
        SignalGroup("SBL", "southbound left", (4,)),
        SignalGroup("WBT", "westbound through and right", (5, 6, 7, 8)),
        SignalGroup("WBL", "westbound left", (9,)),
        SignalGroup("NBT", "northbound through and right", (10, 11, 12, 13)),
        SignalGroup("NBL", "northbound left", (14,)),
        SignalGroup("EBT", "eastbound through and right", (15, 16, 17, 18)),
        SignalGroup("EBL", "eastbound left", (19,)),
    ),
    study_edge="N2C",
    study_signal_group="SBT",
    study_stop_line_m=((-16.0, 20.0), (0.0, 20.0)),
    study_direction_m=(0.0, -1.0),
    # Calibrated so that an hour holds about the paper's 4,035 tracked trajectories.
    demand_veh_per_h={"N2C": 800.0, "S2C": 800.0, "E2C": 650.0, "W2C": 650.0},
    movements=_movements(),
    approach_edges=_APPROACHES,
    nominal_durations_s={
        "SBT": {"G": 31.0, "Y": 4.0, "R": 55.0}, "NBT": {"G": 31.0, "Y": 4.0, "R": 55.0},
        "EBL": {"G": 10.0, "Y": 3.0, "R": 77.0}, "WBL": {"G": 10.0, "Y": 3.0, "R": 77.0},
        "EBT": {"G": 22.0, "Y": 4.0, "R": 64.0}, "WBT": {"G": 22.0, "Y": 4.0, "R": 64.0},
        "SBL": {"G": 8.0, "Y": 3.0, "R": 79.0}, "NBL": {"G": 8.0, "Y": 3.0, "R": 79.0},
    },
)
