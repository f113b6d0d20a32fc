"""One SUMO evaluation episode through libsumo: observe the study approach, let the controller
decide, apply the safety law, record every vehicle-step.

Safety law (DESIGN.md, paper §4.4.2), for every controlled CAV at every 0.5 s step:
    v(t) = clip(v(t − Δt) + min(a_policy, a_IDM)·Δt, 0, v_max)
a_IDM is the CAV's own SUMO IDM (paper Table 2) response to its leader (`getFollowSpeed`) and,
when the light is red, or yellow with room to stop, to the stop line (`getStopSpeed`). The
speed is set with `setSpeed`; the vehicle keeps SUMO's default speed mode 31 (safe speed,
maximum acceleration and deceleration, right of way, braking at red), a second layer under
the law that never lets a CAV drive faster than SUMO's own IDM would. The controller takes a CAV
over where it enters the control zone (`ScenarioConfig.zone_start`, the data's support): before
that SUMO's IDM drives it. A CAV is released to SUMO (`setSpeed(-1)`) once it leaves the study
approach. Only vehicle-steps inside the zone are recorded, so every method is measured over the
same stretch; `controlled` marks the steps a controller decided and `ood` those whose observation
lay outside the policy's training support (`Controller.out_of_support`).
"""

from __future__ import annotations

import bisect
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import polars as pl

from pipelines import features as F
from pipelines.simulation.controllers import Controller
from pipelines.simulation.faults import FaultConfig, FaultModel
from pipelines.paths import DataRoot
from pipelines.rewards import time_to_collision
from pipelines.simulation.scenario import GLOSA_OPTIONS, IDM_PARAMS, ScenarioConfig, write_routes
from pipelines.sites import Site
from pipelines.spat import SpatTimeline
from pipelines.sites.network import SUMO_STATE_LETTER, build_network, load_libsumo, sumo_binary

_I = {name: i for i, name in enumerate(F.STATE_NAMES)}
#: Per vehicle of the study approach (s of simulation time, null where it never happened): when the
#: demand scheduled it to depart, when it was on the approach first, when it entered the control
#: zone, and its last step on the approach before it crossed the stop line.
VEHICLE_COLUMNS = ("veh_id", "is_cav", "depart_s", "inserted_s", "zone_s", "line_s")
#: How far ahead a vehicle sees its leader (m): about the drone view's approach.
LEADER_RANGE_M = 200.0


@dataclass
class EpisodeResult:
    steps: pl.DataFrame
    #: One row per vehicle the demand sent onto the study approach: `VEHICLE_COLUMNS`.
    vehicles: pl.DataFrame
    collisions: list[dict]
    decisions: int
    decision_time_s: float
    wall_s: float
    sim_s: float
    meta: dict = field(default_factory=dict)


class SignalProgram:
    """SPaT of one signal group from the running fixed-time program, as a timeline over many cycles."""

    def __init__(self, traci, tls_id: str, link_index: int, horizon_s: float):
        program = traci.trafficlight.getProgram(tls_id)
        logic = next(p for p in traci.trafficlight.getAllProgramLogics(tls_id) if p.programID == program)
        durations = [float(p.duration) for p in logic.phases]
        states = [SUMO_STATE_LETTER[p.state[link_index]] for p in logic.phases]
        # Anchor the cycle on the running phase: its end is getNextSwitch.
        now = traci.simulation.getTime()
        phase = traci.trafficlight.getPhase(tls_id)
        phase_start = traci.trafficlight.getNextSwitch(tls_id) - durations[phase]
        cycle_start = phase_start - sum(durations[:phase])
        cycle = sum(durations)
        starts, ends, letters = [], [], []
        t = cycle_start - cycle
        while t < now + horizon_s + cycle:
            for d, s in zip(durations, states):
                if letters and letters[-1] == s and abs(ends[-1] - t) < 1e-9:
                    ends[-1] = t + d
                else:
                    starts.append(t)
                    ends.append(t + d)
                    letters.append(s)
                t += d
        self.timeline = SpatTimeline(np.array(starts), np.array(ends), np.array(letters),
                                     average_s={}, repaired_s=0.0, overlap_s=0.0, gaps=0, filled_s=0.0)
        self._starts = starts
        self._green_starts = [a for a, s in zip(starts, letters) if s == "G"]

    def at(self, t: float) -> tuple[float, float, float]:
        """(t_cur, t_next, p_cur) at time t: `features.spat_features`, on one instant without numpy overhead."""
        tl = self.timeline
        i = bisect.bisect_right(self._starts, t) - 1
        j = bisect.bisect_right(self._green_starts, t)
        t_cur, t_next, p_cur = F.spat_features(tl.states[i], tl.ends[i], self._green_starts[j], t)
        return float(t_cur), float(t_next), float(p_cur)

    def state(self, t: float) -> str:
        return str(self.timeline.states[bisect.bisect_right(self._starts, t) - 1])


_LANE_LENGTH: dict[str, float] = {}


def _lane_length(traci, lane: str) -> float:
    if lane not in _LANE_LENGTH:
        _LANE_LENGTH[lane] = traci.lane.getLength(lane)
    return _LANE_LENGTH[lane]


def subscribe_vars(traci) -> list[int]:
    tc = traci.constants
    return [tc.VAR_LANE_ID, tc.VAR_LANEPOSITION, tc.VAR_SPEED, tc.VAR_ACCELERATION, tc.VAR_LEADER]


def subscribe(traci, veh_id: str) -> None:
    """One subscription per vehicle: its lane, position, speed, acceleration and leader, read in one call per step."""
    traci.vehicle.subscribe(veh_id, subscribe_vars(traci), parameters={traci.constants.VAR_LEADER: LEADER_RANGE_M})


def _query(traci, veh_ids: list[str]) -> dict[str, dict]:
    """The subscription's values through single calls, for callers that do not subscribe."""
    tc = traci.constants
    out = {}
    for vid in veh_ids:
        out[vid] = {tc.VAR_LANE_ID: traci.vehicle.getLaneID(vid), tc.VAR_LANEPOSITION: traci.vehicle.getLanePosition(vid),
                    tc.VAR_SPEED: traci.vehicle.getSpeed(vid), tc.VAR_ACCELERATION: traci.vehicle.getAcceleration(vid),
                    tc.VAR_LEADER: traci.vehicle.getLeader(vid, LEADER_RANGE_M)}
    return out


def observe(traci, veh_ids: list[str], spat: tuple[float, float, float], min_gap: float,
            subs: dict[str, dict] | None = None, approach_ids: set[str] | None = None):
    """State batch (n × 8, `features.STATE` order) of vehicles on the study approach, and the leaders' raw facts.

    The state's leader follows the MDP's definition — the vehicle ahead in the same lane before
    the stop line, i.e. one of `approach_ids` (default: `veh_ids`) — so that training and
    deployment agree; the facts
    keep the physical leader (`getLeader`, which also sees past the stop line) for the safety
    law and the safety metrics. `subs` are this step's subscription results
    (`getAllSubscriptionResults`); without them the values are queried one call at a time."""
    tc = traci.constants
    if subs is None:
        subs = _query(traci, veh_ids)
    k_lane, k_pos, k_speed, k_acc, k_lead = (tc.VAR_LANE_ID, tc.VAR_LANEPOSITION, tc.VAR_SPEED,
                                             tc.VAR_ACCELERATION, tc.VAR_LEADER)
    # Plain lists in the loop, arrays once at the end: element-wise numpy stores cost more than the maths.
    lanes, d, v, a, has, gap, v_l, a_l, leader_ids = [], [], [], [], [], [], [], [], []
    for vid in veh_ids:
        r = subs[vid]
        lane = r[k_lane]
        lanes.append(int(lane[lane.rindex("_") + 1:]))
        d.append(_lane_length(traci, lane) - r[k_pos])
        v.append(r[k_speed])
        a.append(r[k_acc])
        lead = r[k_lead]
        if lead and lead[0]:
            lid = lead[0]
            lr = subs.get(lid) or _query(traci, [lid])[lid]
            has.append(True)
            gap.append(lead[1] + min_gap)  # SUMO's gap leaves out minGap; ours is bumper to bumper
            v_l.append(lr[k_speed])
            a_l.append(lr[k_acc])
            leader_ids.append(lid)
        else:
            has.append(False)
            gap.append(0.0)
            v_l.append(0.0)
            a_l.append(0.0)
            leader_ids.append(None)
    n = len(veh_ids)
    on_approach = approach_ids if approach_ids is not None else set(veh_ids)
    same_lane = np.array([lid is not None and lid in on_approach for lid in leader_ids], dtype=bool)
    has, gap, v_l, a_l, v, a, d = (np.array(x, dtype=bool if x is has else float) for x in (has, gap, v_l, a_l, v, a, d))
    dd, dv, da = F.leader_features(same_lane, gap, v, v_l, a, a_l)
    obs = np.empty((n, len(F.STATE_NAMES)))
    obs[:, _I["d"]], obs[:, _I["v"]] = d, v
    obs[:, _I["t_cur"]], obs[:, _I["t_next"]], obs[:, _I["p_cur"]] = spat
    obs[:, _I["dd"]], obs[:, _I["dv"]], obs[:, _I["da"]] = dd, dv, da
    return obs, {"has_leader": has, "gap": gap, "v_leader": v_l, "a": a, "leader_id": leader_ids, "lane": lanes}


def shield_speeds(traci, veh_ids, obs, facts, accel, state_letter: str, step_s: float) -> tuple[np.ndarray, np.ndarray]:
    """The safety law: the commanded speeds and the IDM accelerations they were bounded by.

    Uses the true observation (`obs`, `facts` from `observe`), never the faulted one: the shield
    is the vehicle's own sensing, not V2X."""
    v = obs[:, _I["v"]].tolist()
    d = obs[:, _I["d"]].tolist()
    v_max, min_gap, decel = IDM_PARAMS["maxSpeed"], IDM_PARAMS["minGap"], IDM_PARAMS["decel"]
    follow, stop = traci.vehicle.getFollowSpeed, traci.vehicle.getStopSpeed
    a_idm = []
    for k, vid in enumerate(veh_ids):
        v_safe = v_max
        lead = facts["leader_id"][k]
        if lead is not None:
            v_safe = min(v_safe, follow(vid, v[k], facts["gap"][k] - min_gap, facts["v_leader"][k], decel, lead))
        if state_letter == "R" or (state_letter == "Y" and d[k] > v[k] ** 2 / (2 * decel)):
            v_safe = min(v_safe, stop(vid, v[k], max(d[k], 0.0)))
        a_idm.append((v_safe - v[k]) / step_s)
    a_idm = np.array(a_idm)
    v = obs[:, _I["v"]]
    a_cmd = np.minimum(F.clip_action(accel), a_idm)
    v_cmd = np.clip(v + a_cmd * step_s, 0.0, IDM_PARAMS["maxSpeed"])
    return v_cmd, a_idm


def sumo_command(net: Path, routes: Path, scn: ScenarioConfig, glosa: bool = False,
                 ssm_file: Path | None = None) -> list[str]:
    """The SUMO command line of a scenario (also what the benchmark runs as plain `sumo`)."""
    cmd = [sumo_binary("sumo"), "--net-file", str(net), "--route-files", str(routes),
           "--step-length", str(scn.step_s), "--seed", str(scn.seed), "--end", str(scn.duration_s),
           "--collision.action", "warn", "--collision.check-junctions", "true",
           "--time-to-teleport", "-1", "--no-step-log", "true", "--no-warnings", "true",
           "--duration-log.disable", "true"]
    if glosa:
        cmd += list(GLOSA_OPTIONS)
    if ssm_file is not None:
        cmd += ["--device.ssm.probability", "1", "--device.ssm.measures", "TTC",
                "--device.ssm.range", str(LEADER_RANGE_M), "--device.ssm.file", str(ssm_file),
                "--device.ssm.thresholds", "1000",  # log every encounter, not only those under 3 s
                "--device.ssm.trajectories", "true"]
    return cmd


def run_episode(site: Site, scn: ScenarioConfig, controller: Controller, faults: FaultConfig = FaultConfig(),
                root: DataRoot | None = None, method: str | None = None,
                ssm_file: Path | None = None) -> EpisodeResult:
    """Simulate one scenario with one controller; every vehicle-step in the control zone after the warm-up.

    With `ssm_file`, SUMO's SSM device logs every vehicle's conflicts (TTC) there, the
    reference our TTC is checked against."""
    root = root or DataRoot.resolve()
    traci = load_libsumo()
    net = build_network(site, root)
    method = method or controller.name
    fault_model = FaultModel(faults, seed=scn.seed)
    controller.reset(scn.seed)
    t_wall = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="ilsg-episode-") as tmp:
        routes = Path(tmp) / "scenario.rou.xml"
        demand = write_routes(routes, site, scn, glosa=controller.glosa)
        traci.start(sumo_command(net, routes, scn, glosa=controller.glosa, ssm_file=ssm_file))
        try:
            result = _loop(traci, site, scn, controller, fault_model, demand, method)
        finally:
            traci.close()
    result.wall_s = time.perf_counter() - t_wall
    result.meta = {"method": method, "fault": faults.name, **scn.as_dict(), **result.meta}
    return result


def _loop(traci, site, scn, controller, fault_model, demand, method) -> EpisodeResult:
    group = site.group(site.study_signal_group)
    kinds = demand.kinds
    zone = scn.zone_start(site)
    inserted, entered, last_seen, crossed = {}, {}, {}, {}  # vehicle → s
    active: set[str] = set()  # on the approach at the last step
    program = None
    columns = ("veh_id", "t_s", "lane", "d", "v", "a", "gap", "v_leader", "has_leader", "leader_id", "phase",
               "controlled", "ood")
    rows = {k: [] for k in columns}
    controlled: set[str] = set()
    collisions: list[dict] = []
    decisions, decision_time = 0, 0.0
    steps = int(round(scn.duration_s / scn.step_s))
    for _ in range(steps):
        traci.simulationStep()
        # The study approach is a source edge: exactly the vehicles departing on it are observed.
        for vid in traci.simulation.getDepartedIDList():
            if traci.vehicle.getRoadID(vid) == site.study_edge:
                subscribe(traci, vid)
        t = traci.simulation.getTime()
        if program is None:
            program = SignalProgram(traci, site.tls_id, group.link_indices[0], scn.duration_s + 600.0)
        for c in traci.simulation.getCollisions():
            collisions.append({"t_s": t, "collider": c.collider, "victim": c.victim, "type": c.type,
                               "lane": c.lane})
        on_approach = list(traci.edge.getLastStepVehicleIDs(site.study_edge))
        subs = traci.vehicle.getAllSubscriptionResults()
        alive = set(traci.vehicle.getIDList())  # once per step, not once per vehicle
        here = set(on_approach)
        for vid in active - here:  # left the approach (no teleports): over the stop line
            crossed[vid] = last_seen[vid]
        active = here
        for vid in set(subs) - here:  # past the stop line: no longer observed
            if vid in alive:
                traci.vehicle.unsubscribe(vid)
        for vid in list(controlled):
            if vid not in on_approach:
                controlled.discard(vid)
                fault_model.forget(vid)
                if vid in alive:
                    traci.vehicle.setSpeed(vid, -1.0)  # back to SUMO past the stop line
        if not on_approach:
            continue
        spat = program.at(t)
        missing = [v for v in on_approach if v not in subs]  # e.g. inserted before the first step
        if missing:
            subs = {**subs, **_query(traci, missing)}
        obs, facts = observe(traci, on_approach, spat, IDM_PARAMS["minGap"], subs)
        letter = program.state(t)
        # The control zone is the data's support (pipelines.support): upstream of it SUMO's IDM
        # drives every vehicle, CAVs included; inside it the controller drives the CAVs.
        in_zone = obs[:, _I["d"]] <= zone
        for vid, z in zip(on_approach, in_zone.tolist()):
            inserted.setdefault(vid, t)
            last_seen[vid] = t
            if z:
                entered.setdefault(vid, t)
        decided = np.zeros(len(on_approach), dtype=bool)
        ood = np.zeros(len(on_approach), dtype=bool)
        if controller.external:
            cav_idx = [k for k, vid in enumerate(on_approach) if in_zone[k] and kinds.get(vid, False)]
            if cav_idx:
                cav_ids = [on_approach[k] for k in cav_idx]
                seen = fault_model.apply(cav_ids, obs[cav_idx])
                t0 = time.perf_counter()
                accel = np.asarray(controller.act(seen, cav_ids), dtype=float)
                decision_time += time.perf_counter() - t0
                decisions += len(cav_ids)
                decided[cav_idx] = True
                ood[cav_idx] = controller.out_of_support(seen)
                cav_facts = {k: [facts[k][i] for i in cav_idx] for k in ("leader_id", "gap", "v_leader")}
                v_cmd, _ = shield_speeds(traci, cav_ids, obs[cav_idx], cav_facts, accel, letter, scn.step_s)
                controller.applied(cav_ids, (v_cmd - obs[cav_idx, _I["v"]]) / scn.step_s)
                for vid, vc in zip(cav_ids, v_cmd):
                    traci.vehicle.setSpeed(vid, float(vc))
                    controlled.add(vid)
        if t <= scn.warmup_s:
            continue
        # Every method is measured over the same zone: only its vehicle-steps are recorded.
        keep = np.flatnonzero(in_zone)
        if keep.size == 0:
            continue
        pick = keep.tolist()
        rows["veh_id"] += [on_approach[k] for k in pick]
        rows["t_s"] += [t] * len(pick)
        rows["lane"] += [facts["lane"][k] for k in pick]
        rows["d"] += obs[keep, _I["d"]].tolist()
        rows["v"] += obs[keep, _I["v"]].tolist()
        rows["a"] += facts["a"][keep].tolist()
        rows["gap"] += facts["gap"][keep].tolist()
        rows["v_leader"] += facts["v_leader"][keep].tolist()
        rows["has_leader"] += facts["has_leader"][keep].tolist()
        rows["leader_id"] += [facts["leader_id"][k] for k in pick]
        rows["phase"] += [letter] * len(pick)
        rows["controlled"] += decided[keep].tolist()
        rows["ood"] += ood[keep].tolist()
    steps_df = _steps_frame(rows, kinds, scn)
    ids = list(demand.study_departures)
    vehicles = pl.DataFrame({
        "veh_id": pl.Series(ids, dtype=pl.String),
        "is_cav": pl.Series([kinds[v] for v in ids], dtype=pl.Boolean),
        "depart_s": pl.Series([demand.study_departures[v] for v in ids], dtype=pl.Float64),
        "inserted_s": pl.Series([inserted.get(v) for v in ids], dtype=pl.Float64),
        "zone_s": pl.Series([entered.get(v) for v in ids], dtype=pl.Float64),
        "line_s": pl.Series([crossed.get(v) for v in ids], dtype=pl.Float64),
    })
    approach_m = _lane_length(traci, f"{site.study_edge}_0")
    return EpisodeResult(steps_df, vehicles, collisions, decisions, decision_time, 0.0, scn.duration_s,
                         meta={"zone_start_m": zone, "approach_length_m": approach_m})


def _steps_frame(rows, kinds, scn: ScenarioConfig) -> pl.DataFrame:
    df = pl.DataFrame({
        "veh_id": pl.Series(rows["veh_id"], dtype=pl.String),
        "t_s": pl.Series(rows["t_s"], dtype=pl.Float64),
        "lane": pl.Series(rows["lane"], dtype=pl.Int64),
        "d": pl.Series(rows["d"], dtype=pl.Float64),
        "v": pl.Series(rows["v"], dtype=pl.Float64),
        "a": pl.Series(rows["a"], dtype=pl.Float64),
        "gap": pl.Series(rows["gap"], dtype=pl.Float64),
        "v_leader": pl.Series(rows["v_leader"], dtype=pl.Float64),
        "has_leader": pl.Series(rows["has_leader"], dtype=pl.Boolean),
        "leader_id": pl.Series(rows["leader_id"], dtype=pl.String),
        "phase": pl.Series(rows["phase"], dtype=pl.String),
        "controlled": pl.Series(rows["controlled"], dtype=pl.Boolean),
        "ood": pl.Series(rows["ood"], dtype=pl.Boolean),
    })
    ttc = time_to_collision(df["has_leader"].to_numpy(), df["gap"].to_numpy(), df["v"].to_numpy(),
                            df["v_leader"].to_numpy())
    return df.with_columns(
        pl.col("veh_id").replace_strict(kinds, default=False, return_dtype=pl.Boolean).alias("is_cav"),
        pl.when(pl.col("has_leader")).then(pl.col("gap")).otherwise(None).alias("gap"),
        pl.Series("ttc", ttc).fill_nan(None),
        pl.when(pl.col("has_leader") & (pl.col("v") > 0.1)).then(pl.col("gap") / pl.col("v"))
        .otherwise(None).alias("time_headway"),
    ).sort("veh_id", "t_s").with_columns(
        (pl.col("a").diff().over("veh_id") / scn.step_s).alias("jerk"),  # null on a vehicle's first step
    ).drop("has_leader", "v_leader")
