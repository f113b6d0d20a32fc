"""The SUMO evaluation scenario on the site (paper §4.1, §5.1): demand by volume level, CAVs
among the study-approach vehicles, IDM human drivers with the paper's Table 2 parameters.

Vehicles arrive on every approach as Poisson processes at `volume` vehicles per hour per
lane; on the study approach's through lanes each arrival is a CAV with probability `mpr`.
Arrival times are uniform over time, hence over the signal cycle; lanes are drawn at random
among the through lanes; every vehicle departs at `depart_speed` (0 by default, as in the
paper). HDVs and CAVs share the IDM parameters; CAVs are told apart by their vType. A CAV is
driven by SUMO's IDM until it enters the control zone (`zone_start_m`), by its controller there.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from pipelines import features as F
from pipelines.demand import approach_lanes, poisson_arrivals
from pipelines.sites import Site
from pipelines.support import zone_start_m

#: Vehicles per hour per lane on every approach.
VOLUME_LEVELS = {"low": 100.0, "medium": 200.0, "high": 300.0}

#: IDM, paper Table 2 (SUMO's defaults): s0, a, b_max, b, v0, startup delay, delta, internal step.
#: Its a and b are the action's bounds (`features.ACTION_HIGH`, `-features.ACTION_LOW`): one definition.
IDM_PARAMS = {
    "minGap": 2.5, "accel": F.ACTION_HIGH, "emergencyDecel": 9.0, "decel": -F.ACTION_LOW, "maxSpeed": 14.0,
    "startupDelay": 0.0, "delta": 4.0, "stepping": 0.25, "tau": 1.0,
}
HDV_TYPE = "hdv"
CAV_TYPE = "cav"
GLOSA_OPTIONS = ("--device.glosa.min-speed", "5", "--device.glosa.max-speedfactor", "1.1")


@dataclass(frozen=True)
class ScenarioConfig:
    """One evaluation scenario; every field is recorded with the results."""

    #: Volume level name (VOLUME_LEVELS) or a number of vehicles per hour per lane.
    volume: str = "medium"
    #: Market penetration rate of CAVs among the study approach's through vehicles.
    mpr: float = 1.0
    seed: int = 0
    #: Simulated seconds, and the first seconds left out of the metrics (network filling up).
    duration_s: float = 600.0
    warmup_s: float = 120.0
    #: Departure speed of every vehicle (m/s); the paper departs CAVs at 0.
    depart_speed: float = 0.0
    #: SUMO step length (s): the decision interval.
    step_s: float = 0.5
    #: Name of the experiment variant (fault, ablation) the results belong to.
    variant: str = "default"
    #: Where the controller takes over a CAV, in m before the stop line: the control zone's start
    #: (`pipelines.support`; before it SUMO's IDM drives the CAV). None: the site's field of view.
    zone_start_m: float | None = None

    @property
    def veh_per_h_per_lane(self) -> float:
        if self.volume in VOLUME_LEVELS:
            return VOLUME_LEVELS[self.volume]
        try:
            return float(self.volume)
        except ValueError:
            raise ValueError(f"unknown volume level {self.volume!r}; known: {', '.join(VOLUME_LEVELS)} "
                             "or a number of vehicles per hour per lane") from None

    def zone_start(self, site: Site) -> float:
        """The control zone's start on `site` (m before the stop line)."""
        return float(self.zone_start_m) if self.zone_start_m is not None else zone_start_m(site)

    def as_dict(self) -> dict:
        return asdict(self)


def _vtype(type_id: str, color: str, glosa: bool) -> str:
    attrs = " ".join(f'{k}="{v}"' for k, v in IDM_PARAMS.items())
    param = '<param key="has.glosa.device" value="true"/>' if glosa else ""
    return (f'    <vType id="{type_id}" vClass="passenger" carFollowModel="IDM" laneChangeModel="LC2013" '
            f'length="5.0" speedFactor="1.0" speedDev="0" color="{color}" {attrs}>{param}</vType>')


@dataclass(frozen=True)
class Demand:
    """Who the routes file sends: every vehicle's kind, and when each vehicle of the study
    approach is scheduled to depart (whether or not SUMO could insert it then)."""

    kinds: dict[str, bool]
    study_departures: dict[str, float]


def write_routes(path: Path, site: Site, cfg: ScenarioConfig, glosa: bool) -> Demand:
    """The routes file of the scenario, and the demand it holds."""
    rng = np.random.default_rng(cfg.seed)
    lines = ['<?xml version="1.0" encoding="UTF-8"?>', "<routes>",
             _vtype(HDV_TYPE, "1,1,0", False), _vtype(CAV_TYPE, "0,0.6,1", glosa)]
    for i, m in enumerate(site.movements):
        lines.append(f'    <route id="r{i}" edges="{m.approach} {m.exit}"/>')
    rates = {a: cfg.veh_per_h_per_lane * len(approach_lanes(site, a)) for a in site.approach_edges}
    departs, moves, lanes = poisson_arrivals(site, rates, cfg.duration_s, rng)
    cav = rng.random(len(departs)) < cfg.mpr
    vehicles = []
    for t, mi, lane, c in zip(departs, moves, lanes, cav):
        m = site.movements[mi]
        is_cav = bool(c) and m.approach == site.study_edge and m.turn == "through"
        vehicles.append((round(float(t), 1), m.approach, int(mi), int(lane), is_cav))
    vehicles.sort()
    kinds, study = {}, {}
    for k, (t, approach, mi, lane, is_cav) in enumerate(vehicles):
        vid = f"{'cav' if is_cav else 'hdv'}{k}"
        kinds[vid] = is_cav
        if approach == site.study_edge:
            study[vid] = t
        lines.append(f'    <vehicle id="{vid}" type="{CAV_TYPE if is_cav else HDV_TYPE}" route="r{mi}" '
                     f'depart="{t:.1f}" departLane="{lane}" departSpeed="{cfg.depart_speed}" departPos="base"/>')
    lines.append("</routes>")
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return Demand(kinds, study)
