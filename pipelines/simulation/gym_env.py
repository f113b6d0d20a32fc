"""A gymnasium environment on the evaluation scenario, for online RL (TD3, paper Table 3).

One ego CAV departs at 0 m/s on a random through lane of the study approach into the scenario's
mixed traffic and SUMO's IDM drives it, like any vehicle, until it enters the control zone
(`ScenarioConfig.zone_start`, the data's support: `pipelines.support`); the episode starts
there, so the first observation lies where the offline data lies (a human driver entering the
drone's view at speed). Each step is 0.5 s; the observation is the MDP state
(`pipelines.features`), the action the acceleration, applied through the same safety law as
every evaluated controller, and the reward comes from `pipelines.rewards`, exactly as in the
offline MDP. The episode terminates when the ego reaches the stop line and is truncated after
`max_steps`. `info["shield_cut"]` says how many m/s² the law took off the commanded acceleration
for the leader or the signal (`harness.shield_cut`); the reward does not see it, since it rewards
the executed motion.
libsumo holds one simulation per process: one environment per process.
"""

from __future__ import annotations

import tempfile
from dataclasses import replace
from pathlib import Path

import gymnasium as gym
import numpy as np

from pipelines import features as F
from pipelines.paths import DataRoot
from pipelines.rewards import RewardConfig, reward_parts, time_to_collision, total_reward
from pipelines.simulation.scenario import CAV_TYPE, IDM_PARAMS, ScenarioConfig, write_routes
from pipelines.simulation.harness import SignalProgram, observe, shield_speeds, sumo_command
from pipelines.sites import DEFAULT_SITE, get_site
from pipelines.demand import approach_lanes
from pipelines.sites.network import build_network, load_libsumo

_I = {n: i for i, n in enumerate(F.STATE_NAMES)}
OBS_LOW = np.asarray(F.OBSERVATION_LOW, dtype=np.float32)
OBS_HIGH = np.asarray(F.OBSERVATION_HIGH, dtype=np.float32)
EGO = "ego"


class SpeedGuidanceEnv(gym.Env):
    metadata = {"render_modes": []}

    def __init__(self, scenario: ScenarioConfig = ScenarioConfig(mpr=0.0, duration_s=3600.0),
                 reward: RewardConfig = RewardConfig(), max_steps: int = 240, warmup_s: float = 60.0,
                 home: str | None = None, site: str = DEFAULT_SITE):
        super().__init__()
        self.observation_space = gym.spaces.Box(OBS_LOW, OBS_HIGH, dtype=np.float32)
        self.action_space = gym.spaces.Box(np.float32(F.ACTION_LOW), np.float32(F.ACTION_HIGH), shape=(1,),
                                           dtype=np.float32)
        self.scenario, self.reward_cfg, self.max_steps, self.warmup_s = scenario, reward, max_steps, warmup_s
        self.site = get_site(site)
        self.zone_start_m = scenario.zone_start(self.site)
        self.root = DataRoot.resolve(home)
        self._traci = None
        self._tmp: tempfile.TemporaryDirectory | None = None
        self._program: SignalProgram | None = None
        self._obs: np.ndarray | None = None
        self._facts: dict | None = None
        self._a_prev = 0.0
        self._steps = 0

    # -- SUMO ----------------------------------------------------------------------------------
    def _start(self, seed: int) -> None:
        self._close_sim()
        traci = load_libsumo()
        net = build_network(self.site, self.root)
        self._tmp = tempfile.TemporaryDirectory(prefix="ilsg-env-")
        routes = Path(self._tmp.name) / "env.rou.xml"
        scn = replace(self.scenario, seed=seed)
        write_routes(routes, self.site, scn, glosa=False)
        traci.start(sumo_command(net, routes, scn))
        self._traci = traci

    def _close_sim(self) -> None:
        if self._traci is not None:
            self._traci.close()
            self._traci = None
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None

    def _observe(self) -> tuple[np.ndarray, dict]:
        t = self._traci.simulation.getTime()
        approach = set(self._traci.edge.getLastStepVehicleIDs(self.site.study_edge))
        obs, facts = observe(self._traci, [EGO], self._program.at(t), IDM_PARAMS["minGap"], approach_ids=approach)
        return obs[0], facts

    def _on_approach(self) -> bool:
        return EGO in self._traci.vehicle.getIDList() and self._traci.vehicle.getRoadID(EGO) == self.site.study_edge

    def _in_zone(self) -> bool:
        if not self._on_approach():
            return False
        v = self._traci.vehicle
        return v.getLanePosition(EGO) >= self._traci.lane.getLength(v.getLaneID(EGO)) - self.zone_start_m

    # -- gymnasium -----------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        sim_seed = int(self.np_random.integers(0, 2**31 - 1))
        self._start(sim_seed)
        traci = self._traci
        for _ in range(int(self.warmup_s / self.scenario.step_s)):
            traci.simulationStep()
        group = self.site.group(self.site.study_signal_group)
        self._program = SignalProgram(traci, self.site.tls_id, group.link_indices[0], 3600.0)
        route = f"r{next(i for i, m in enumerate(self.site.movements) if m.approach == self.site.study_edge and m.turn == 'through')}"
        lanes = approach_lanes(self.site, self.site.study_edge, "through")
        lane = lanes[int(self.np_random.integers(0, len(lanes)))]
        traci.vehicle.add(EGO, route, typeID=CAV_TYPE, departLane=str(lane), departSpeed="0", departPos="base")
        # SUMO's IDM drives the ego from its departure (0 m/s, the paper's) to the control zone.
        for _ in range(int(600 / self.scenario.step_s)):
            traci.simulationStep()
            if self._in_zone():
                break
        else:
            raise RuntimeError(f"the ego vehicle did not reach the control zone ({self.zone_start_m:g} m before the "
                               "stop line) within 600 s of its departure")
        self._obs, self._facts = self._observe()
        self._a_prev, self._steps = 0.0, 0
        return self._clip(self._obs), {}

    def step(self, action):
        traci = self._traci
        a = float(np.clip(np.asarray(action, dtype=float).reshape(-1)[0], F.ACTION_LOW, F.ACTION_HIGH))
        s = self._obs
        t = traci.simulation.getTime()
        letter = self._program.state(t)
        facts = {k: self._facts[k] for k in ("leader_id", "gap", "v_leader")}
        v_cmd, cut = shield_speeds(traci, [EGO], s[None, :], facts, np.array([a]), str(letter), self.scenario.step_s)
        traci.vehicle.setSpeed(EGO, float(v_cmd[0]))
        traci.simulationStep()
        self._steps += 1
        if self._on_approach():
            s2, self._facts = self._observe()
            terminated = False
        else:  # past the stop line: the last state is the crossing itself
            s2 = s.copy()
            s2[_I["d"]] = min(0.0, s[_I["d"]] - s[_I["v"]] * self.scenario.step_s)
            if EGO in traci.vehicle.getIDList():
                s2[_I["v"]] = traci.vehicle.getSpeed(EGO)
            s2[[_I["dd"], _I["dv"], _I["da"]]] = [F.NO_LEADER["dd"], F.NO_LEADER["dv"], F.NO_LEADER["da"]]
            terminated = True
        a_exec = float(np.clip((s2[_I["v"]] - s[_I["v"]]) / self.scenario.step_s, F.ACTION_LOW, F.ACTION_HIGH))
        jerk = (a_exec - self._a_prev) / self.scenario.step_s
        has_next = s2[_I["dd"]] < F.NO_LEADER["dd"]
        ttc = time_to_collision(has_next, s2[_I["dd"]], s2[_I["v"]], s2[_I["v"]] + s2[_I["dv"]])
        parts = reward_parts(s[_I["d"]] - s2[_I["d"]], jerk, ttc, s[_I["v"]], self.reward_cfg)
        reward = float(total_reward(parts, self.reward_cfg))
        self._obs, self._a_prev = s2, a_exec
        truncated = not terminated and self._steps >= self.max_steps
        ttc = float(ttc)
        info = {k: float(v) for k, v in parts.items()} | {"ttc": None if np.isnan(ttc) else ttc, "jerk": jerk,
                                                            "a": a_exec, "shield_cut": float(cut[0])}
        return self._clip(s2), reward, terminated, truncated, info

    def _clip(self, s: np.ndarray) -> np.ndarray:
        return np.clip(s, OBS_LOW, OBS_HIGH).astype(np.float32)

    def close(self) -> None:
        self._close_sim()
