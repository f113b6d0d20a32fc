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
same stretch; `controlled` marks the steps a controller decided, `ood` those whose observation
lay outside the policy's training support (`Controller.out_of_support`), and `shield_cut` how
much the law lowered the controller's acceleration for its leader or the signal (`shield_cut`).
"""

from __future__ import annotations

import bisect
import tempfile
import time
from itertools import compress
from operator import itemgetter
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

    def at_many(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """`at` for many instants at once (the same arithmetic, element by element)."""
        tl = self.timeline
        i = np.searchsorted(tl.starts, t, side="right") - 1
        j = np.searchsorted(np.asarray(self._green_starts, dtype=float), t, side="right")
        return F.spat_features(tl.states[i], tl.ends[i], np.asarray(self._green_starts, dtype=float)[j], t)

    def states_at(self, t: np.ndarray) -> list[str]:
        """`state` for many instants at once."""
        return self.timeline.states[np.searchsorted(self.timeline.starts, t, side="right") - 1].tolist()


_LANE_LENGTH: dict[str, float] = {}
#: A lane's index on its edge, by lane id: parsed once, not once per vehicle and step.
_LANE_INDEX: dict[str, int] = {}


def _lane_length(traci, lane: str) -> float:
    if lane not in _LANE_LENGTH:
        _LANE_LENGTH[lane] = traci.lane.getLength(lane)
    return _LANE_LENGTH[lane]


def _lane_facts(traci, lane_ids: list[str]) -> tuple[list[int], list[float]]:
    """Each lane's index on its edge and its length."""
    try:
        return list(map(_LANE_INDEX.__getitem__, lane_ids)), list(map(_LANE_LENGTH.__getitem__, lane_ids))
    except KeyError:  # a lane seen for the first time
        for lane in lane_ids:
            _LANE_INDEX[lane] = int(lane[lane.rindex("_") + 1:])
            _lane_length(traci, lane)
        return list(map(_LANE_INDEX.__getitem__, lane_ids)), list(map(_LANE_LENGTH.__getitem__, lane_ids))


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


def _motion(traci, veh_id: str) -> tuple[float, float]:
    """(speed, acceleration) of a vehicle that is not subscribed (a leader from another approach)."""
    return traci.vehicle.getSpeed(veh_id), traci.vehicle.getAcceleration(veh_id)


def observe(traci, veh_ids: list[str], spat: tuple[float, float, float], min_gap: float,
            subs: dict[str, dict] | None = None, approach_ids: set[str] | None = None):
    """State batch (n × 8, `features.STATE` order) of vehicles on the study approach, and the leaders' raw facts.

    The state's leader follows the MDP's definition — the vehicle ahead in the same lane before
    the stop line, i.e. one of `approach_ids` (default: `veh_ids`) — so that training and
    deployment agree; the facts
    keep the physical leader (`getLeader`, which also sees past the stop line) for the safety
    law and the safety metrics. `subs` are this step's subscription results
    (`getAllSubscriptionResults`); without them the values are queried one call at a time."""
    obs, facts, _ = _observe(traci, veh_ids, spat, min_gap, subs, approach_ids)
    return obs, facts


#: Rows of `_observe`'s value block: what is recorded (the first five, in `_Recording.FLOATS` order),
#: then the leader's acceleration and whether the leader is a physical one / on the approach.
_D, _V, _A, _GAP, _VL, _AL, _HAS, _SAME = range(8)


def _observe(traci, veh_ids, spat, min_gap, subs=None, approach_ids=None):
    """`observe`, and the block of raw values (8 × n, rows `_D` … `_SAME`) the recording copies from."""
    tc = traci.constants
    if subs is None:
        subs = _query(traci, veh_ids)
    k_speed, k_acc = tc.VAR_SPEED, tc.VAR_ACCELERATION
    on_approach = approach_ids if approach_ids is not None else set(veh_ids)
    # The subscription's values column by column (C-level loops over the vehicles), the leaders in
    # one Python pass, then every feature of every vehicle at once in numpy.
    rows = list(map(subs.__getitem__, veh_ids))
    lanes, lengths = _lane_facts(traci, list(map(itemgetter(tc.VAR_LANE_ID), rows)))
    n = len(rows)
    leader_ids = [None] * n
    has, same, gap, v_l, a_l = ([0.0] * n for _ in range(5))
    for k, lead in enumerate(map(itemgetter(tc.VAR_LEADER), rows)):
        if lead and lead[0]:
            lid = lead[0]
            lr = subs.get(lid)
            if lr is not None:
                v_l[k], a_l[k] = lr[k_speed], lr[k_acc]
            else:
                v_l[k], a_l[k] = _motion(traci, lid)
            has[k] = 1.0
            same[k] = lid in on_approach
            gap[k] = lead[1] + min_gap  # SUMO's gap leaves out minGap; ours is bumper to bumper
            leader_ids[k] = lid
    block = np.array((lengths, list(map(itemgetter(tc.VAR_LANEPOSITION), rows)), list(map(itemgetter(k_speed), rows)),
                      list(map(itemgetter(k_acc), rows)), gap, v_l, a_l, has, same), dtype=float)
    block[1] = block[0] - block[1]  # d: the lane's length minus the position on it
    block = block[1:]  # rows _D … _SAME
    d_, v_, a_, gap_, v_l_, a_l_ = block[_D], block[_V], block[_A], block[_GAP], block[_VL], block[_AL]
    has_, same_lane = block[_HAS] != 0.0, block[_SAME] != 0.0
    dd, dv, da = F.leader_features(same_lane, gap_, v_, v_l_, a_, a_l_)
    obs = np.empty((n, len(F.STATE_NAMES)))
    obs[:, _I["d"]], obs[:, _I["v"]] = d_, v_
    obs[:, _I["t_cur"]], obs[:, _I["t_next"]], obs[:, _I["p_cur"]] = spat
    obs[:, _I["dd"]], obs[:, _I["dv"]], obs[:, _I["da"]] = dd, dv, da
    facts = {"has_leader": has_, "gap": gap_, "v_leader": v_l_, "a": a_, "leader_id": leader_ids, "lane": lanes}
    return obs, facts, block


def shield_speeds(traci, veh_ids, obs, facts, accel, state_letter: str, step_s: float) -> tuple[np.ndarray, np.ndarray]:
    """The safety law: the commanded speeds, and how much it cut each command (`shield_cut`).

    Uses the true observation (`obs`, `facts` from `observe`), never the faulted one: the shield
    is the vehicle's own sensing, not V2X."""
    v_max, min_gap, decel = IDM_PARAMS["maxSpeed"], IDM_PARAMS["minGap"], IDM_PARAMS["decel"]
    follow, stop = traci.vehicle.getFollowSpeed, traci.vehicle.getStopSpeed
    v_col, d_col = obs[:, _I["v"]], obs[:, _I["d"]]
    v, d = v_col.tolist(), d_col.tolist()
    leaders, gaps, v_leaders = facts["leader_id"], facts["gap"], facts["v_leader"]
    gaps = gaps.tolist() if isinstance(gaps, np.ndarray) else gaps
    v_leaders = v_leaders.tolist() if isinstance(v_leaders, np.ndarray) else v_leaders
    red, yellow = state_letter == "R", state_letter == "Y"
    v_safe = [v_max] * len(v)
    for k, vid in enumerate(veh_ids):
        lead = leaders[k]
        if lead is not None:
            v_safe[k] = min(v_max, follow(vid, v[k], gaps[k] - min_gap, v_leaders[k], decel, lead))
        if red or (yellow and d[k] > v[k] ** 2 / (2 * decel)):
            v_safe[k] = min(v_safe[k], stop(vid, v[k], max(d[k], 0.0)))
    a_idm = (np.array(v_safe) - v_col) / step_s
    a_cmd = np.minimum(F.clip_action(accel), a_idm)
    v_cmd = np.clip(v_col + a_cmd * step_s, 0.0, v_max)
    return v_cmd, shield_cut(accel, a_idm, v_col, step_s)


def shield_cut(accel, a_idm: np.ndarray, v: np.ndarray, step_s: float) -> np.ndarray:
    """How much the safety law lowered each commanded acceleration (m/s², ≥ 0) for the leader or
    the signal: the command, after the action bounds and the speed limit, less the IDM bound. A
    command the speed limit alone capped, or one braking harder than to a standstill, was not cut.
    A policy that drives only because the law brakes for it shows here, whatever its TTC."""
    v_max = IDM_PARAMS["maxSpeed"]
    wanted = np.minimum(F.clip_action(np.asarray(accel, dtype=float)), (v_max - np.asarray(v)) / step_s)
    return np.maximum(wanted - a_idm, 0.0)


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
                ssm_file: Path | None = None, sumo=None) -> EpisodeResult:
    """Simulate one scenario with one controller; every vehicle-step in the control zone after the warm-up.

    With `ssm_file`, SUMO's SSM device logs every vehicle's conflicts (TTC) there, the
    reference our TTC is checked against. `sumo` is the TraCI module to drive (default libsumo;
    the benchmark passes one that counts the calls)."""
    root = root or DataRoot.resolve()
    traci = sumo if sumo is not None else load_libsumo()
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


class _Recording:
    """The recorded vehicle-steps, column by column in preallocated arrays (doubled when full): one
    block copy per step and column group, no Python object per row. Vehicle ids are the strings
    SUMO returned, kept by reference."""

    #: Float columns, the first rows of `_observe`'s value block.
    FLOATS = ("d", "v", "a", "gap", "v_leader")

    def __init__(self, capacity: int = 1 << 14):
        self.n = 0
        self.floats = np.empty((len(self.FLOATS), capacity))
        self.lane = np.empty(capacity, dtype=np.int64)
        self.flags = np.empty((3, capacity), dtype=bool)  # has_leader, controlled, ood
        self.cut = np.empty(capacity)  # shield_cut
        self.veh_id: list[str] = []
        self.leader_id: list[str | None] = []
        self.step_t: list[float] = []
        self.step_phase: list[str] = []
        self.step_rows: list[int] = []

    def _reserve(self, rows: int) -> None:
        if self.n + rows <= len(self.lane):
            return
        size = max(2 * len(self.lane), self.n + rows)
        for name in ("floats", "lane", "flags", "cut"):
            old = getattr(self, name)
            new = np.empty((*old.shape[:-1], size), dtype=old.dtype)
            new[..., : self.n] = old[..., : self.n]
            setattr(self, name, new)

    def add(self, t: float, phase: str, veh_ids, leader_ids, block: np.ndarray, lanes, decided: np.ndarray,
            ood: np.ndarray, cut: np.ndarray) -> None:
        """One step's rows: `block` is `_observe`'s value block (or its in-zone columns)."""
        rows = block.shape[1]
        self._reserve(rows)
        start, end = self.n, self.n + rows
        self.floats[:, start:end] = block[: len(self.FLOATS)]
        self.flags[0, start:end] = block[_HAS]
        self.flags[1, start:end] = decided
        self.flags[2, start:end] = ood
        self.cut[start:end] = cut
        self.lane[start:end] = lanes
        self.veh_id.extend(veh_ids)
        self.leader_id.extend(leader_ids)
        self.step_t.append(t)
        self.step_phase.append(phase)
        self.step_rows.append(rows)
        self.n = end

    def columns(self) -> dict[str, pl.Series]:
        n, f = self.n, self.floats
        counts = np.asarray(self.step_rows, dtype=np.int64)
        out = {
            "veh_id": pl.Series(self.veh_id, dtype=pl.String),
            "t_s": pl.Series(np.repeat(np.asarray(self.step_t, dtype=float), counts), dtype=pl.Float64),
            "lane": pl.Series(self.lane[:n], dtype=pl.Int64),
            **{name: pl.Series(f[i, :n], dtype=pl.Float64) for i, name in enumerate(self.FLOATS)},
            "has_leader": pl.Series(self.flags[0, :n], dtype=pl.Boolean),
            "leader_id": pl.Series(self.leader_id, dtype=pl.String),
            "phase": pl.Series(self.step_phase, dtype=pl.String).gather(
                pl.Series(np.repeat(np.arange(len(counts)), counts), dtype=pl.UInt32)),
            "controlled": pl.Series(self.flags[1, :n], dtype=pl.Boolean),
            "ood": pl.Series(self.flags[2, :n], dtype=pl.Boolean),
            "shield_cut": pl.Series(self.cut[:n], dtype=pl.Float64),
        }
        return {k: out[k] for k in _STEP_COLUMNS}


#: `decided` and `ood` of a step without a decision, and its `shield_cut` (the recording broadcasts them).
_NONE = np.zeros(1, dtype=bool)
_NO_CUT = np.zeros(1)

_STEP_COLUMNS = ("veh_id", "t_s", "lane", "d", "v", "a", "gap", "v_leader", "has_leader", "leader_id", "phase",
                 "controlled", "ood", "shield_cut")


def _loop(traci, site, scn, controller, fault_model, demand, method) -> EpisodeResult:
    """The episode, step by step. What SUMO is asked per step is kept to a few calls: the
    simulation's and the study edge's subscriptions (time, departures; the vehicles on the
    approach, in SUMO's order), one call for every subscribed vehicle's lane, position, speed,
    acceleration and leader, the collisions, and per controlled CAV its IDM bounds and its speed."""
    tc = traci.constants
    group = site.group(site.study_signal_group)
    kinds = demand.kinds
    study = demand.study_departures  # the vehicles whose route starts on the study approach
    zone = scn.zone_start(site)
    inserted, entered, crossed = {}, {}, {}  # vehicle → s
    active: set[str] = set()  # on the approach at the last step
    t_prev = None
    program = None
    rec = _Recording()
    controlled: set[str] = set()
    collisions: list[dict] = []
    decisions, decision_time = 0, 0.0
    steps = int(round(scn.duration_s / scn.step_s))
    step_s, min_gap, warmup = scn.step_s, IDM_PARAMS["minGap"], scn.warmup_s
    k_time, k_departed = tc.VAR_TIME, tc.VAR_DEPARTED_VEHICLES_IDS
    traci.simulation.subscribe([k_time, k_departed])
    traci.edge.subscribe(site.study_edge, [tc.LAST_STEP_VEHICLE_ID_LIST])
    sim_results, edge_results = traci.simulation.getSubscriptionResults, traci.edge.getSubscriptionResults
    vehicle_results, get_collisions = traci.vehicle.getAllSubscriptionResults, traci.simulation.getCollisions
    set_speed, k_ids = traci.vehicle.setSpeed, tc.LAST_STEP_VEHICLE_ID_LIST
    spat_at = letter_at = None
    for m in range(steps):
        traci.simulationStep()
        sim = sim_results()
        # The study approach is a source edge: exactly the vehicles departing on it are observed.
        for vid in sim[k_departed]:
            if vid in study:
                subscribe(traci, vid)
        t = sim[k_time]
        if program is None:
            program = SignalProgram(traci, site.tls_id, group.link_indices[0], scn.duration_s + 600.0)
            # SPaT depends on the time only: every step's, at once.
            times = t + step_s * np.arange(steps - m)
            spat_at = dict(zip(times.tolist(), zip(*(x.tolist() for x in program.at_many(times)))))
            letter_at = dict(zip(times.tolist(), program.states_at(times)))
        for c in get_collisions():
            collisions.append({"t_s": t, "collider": c.collider, "victim": c.victim, "type": c.type,
                               "lane": c.lane})
        on_approach = edge_results(site.study_edge)[k_ids]
        subs = vehicle_results()
        here = set(on_approach)
        for vid in active - here:  # left the approach (no teleports): over the stop line
            crossed[vid] = t_prev
            if vid in subs:
                traci.vehicle.unsubscribe(vid)  # past the stop line: no longer observed
            if vid in controlled:
                controlled.discard(vid)
                fault_model.forget(vid)
                if vid in subs:
                    set_speed(vid, -1.0)  # back to SUMO past the stop line
        for vid in here - active:
            inserted.setdefault(vid, t)
        active, t_prev = here, t
        if not on_approach:
            continue
        spat = spat_at.get(t) or program.at(t)
        missing = [v for v in on_approach if v not in subs]  # e.g. inserted before the first step
        if missing:
            subs = {**subs, **_query(traci, missing)}
        obs, facts, block = _observe(traci, on_approach, spat, min_gap, subs, here)
        letter = letter_at.get(t) or program.state(t)
        # The control zone is the data's support (pipelines.support): upstream of it SUMO's IDM
        # drives every vehicle, CAVs included; inside it the controller drives the CAVs.
        in_zone = obs[:, _I["d"]] <= zone
        zone_list = in_zone.tolist()
        for vid in compress(on_approach, zone_list):
            if vid not in entered:
                entered[vid] = t
        n = len(on_approach)
        decided = ood = _NONE
        cut = _NO_CUT
        if controller.external:
            cav = [z and kinds.get(vid, False) for vid, z in zip(on_approach, zone_list)]
            if any(cav):
                cav_idx = [k for k, c in enumerate(cav) if c]
                cav_ids = [on_approach[k] for k in cav_idx]
                cav_obs = obs[cav_idx]
                seen = fault_model.apply(cav_ids, cav_obs)
                t0 = time.perf_counter()
                accel = np.asarray(controller.act(seen, cav_ids), dtype=float)
                decision_time += time.perf_counter() - t0
                decisions += len(cav_ids)
                decided = np.array(cav, dtype=bool)
                ood = np.zeros(n, dtype=bool)
                ood[cav_idx] = controller.out_of_support(seen)
                leaders = facts["leader_id"]
                cav_facts = {"leader_id": [leaders[k] for k in cav_idx], "gap": block[_GAP, cav_idx],
                             "v_leader": block[_VL, cav_idx]}
                v_cmd, cav_cut = shield_speeds(traci, cav_ids, cav_obs, cav_facts, accel, letter, step_s)
                cut = np.zeros(n)
                cut[cav_idx] = cav_cut
                controller.applied(cav_ids, (v_cmd - cav_obs[:, _I["v"]]) / step_s)
                for vid, vc in zip(cav_ids, v_cmd.tolist()):
                    set_speed(vid, vc)
                controlled.update(cav_ids)
        if t <= warmup:
            continue
        # Every method is measured over the same zone: only its vehicle-steps are recorded.
        if all(zone_list):
            rec.add(t, letter, on_approach, facts["leader_id"], block, facts["lane"], decided, ood, cut)
        elif any(zone_list):
            rec.add(t, letter, compress(on_approach, zone_list), compress(facts["leader_id"], zone_list),
                    block[:, in_zone], list(compress(facts["lane"], zone_list)),
                    decided if decided is _NONE else decided[in_zone], ood if ood is _NONE else ood[in_zone],
                    cut if cut is _NO_CUT else cut[in_zone])
    steps_df = _steps_frame(rec.columns(), kinds, scn)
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


def _steps_frame(columns: dict[str, pl.Series], kinds, scn: ScenarioConfig) -> pl.DataFrame:
    df = pl.DataFrame(columns)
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
