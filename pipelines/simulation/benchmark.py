"""The simulation benchmark: a controlled SUMO run of the harness next to the plain `sumo` binary
on the same scenario (interleaved, best of `REPEATS`), the TraCI calls the harness makes per step,
then the MPC's and a policy's per-decision times."""

from __future__ import annotations

import tempfile
import time
from collections import Counter
from pathlib import Path

import numpy as np

from pipelines.measure import peak_rss_mb
from pipelines.paths import DataRoot

#: Interleaved turns of each timed side; the best counts (single runs wander by a third here).
REPEATS = 5
#: The benchmark's control zone (m before the stop line): longer than the 400 m approach, so every
#: CAV is decided for from its departure and every vehicle-step recorded — the harness's worst case.
BENCH_ZONE_M = 1000.0


class _CountingDomain:
    """A TraCI domain (`vehicle`, `simulation` …) whose every function call is counted."""

    def __init__(self, domain, name: str, calls: Counter):
        self._domain, self._name, self._calls = domain, name, calls

    def __getattr__(self, attr):
        value = getattr(self._domain, attr)
        if not callable(value):
            return value
        key, calls = f"{self._name}.{attr}", self._calls

        def counted(*args, **kwargs):
            calls[key] += 1
            return value(*args, **kwargs)
        return counted


class CountingTraci:
    """libsumo with every call into SUMO counted, by function (`calls`); starting and closing the
    simulation, once per episode, are not counted."""

    DOMAINS = ("simulation", "vehicle", "edge", "lane", "trafficlight")

    def __init__(self, traci):
        self._traci, self.calls = traci, Counter()
        self.constants = traci.constants
        for name in self.DOMAINS:
            setattr(self, name, _CountingDomain(getattr(traci, name), name, self.calls))

    def start(self, cmd):
        return self._traci.start(cmd)

    def close(self):
        return self._traci.close()

    def simulationStep(self, *args):
        self.calls["simulationStep"] += 1
        return self._traci.simulationStep(*args)



def bench_sim(root: DataRoot, duration_s: float = 600.0, seed: int = 1) -> dict[str, float | int | None]:
    """A controlled SUMO run (every CAV observed, decided for and driven through the safety law,
    every vehicle-step recorded; the controller a constant, so that the harness is what is
    timed) next to the plain `sumo` binary on the same network, routes and seed; then the same
    run with the MPC, for its per-decision times."""
    import subprocess

    from pipelines.simulation.controllers import ConstantController
    from pipelines.simulation.controllers.mpc import MpcController
    from pipelines.simulation.scenario import ScenarioConfig, write_routes
    from pipelines.simulation.harness import run_episode, sumo_command
    from pipelines.sites import get_site
    from pipelines.sites.network import build_network

    site = get_site()
    # The control zone is the whole approach here: every CAV is decided for from its departure and
    # every vehicle-step recorded, the harness's worst case (evaluations hand over at the data's zone).
    scn = ScenarioConfig(duration_s=duration_s, warmup_s=60.0, seed=seed, mpr=1.0, zone_start_m=BENCH_ZONE_M)
    net = build_network(site, root)
    # Interleaved, best of REPEATS for both timed sides: this machine's timings wander by a third
    # between runs, and interleaving gives both sides the same weather.
    controlled_s, bare_s, decisions = [], [], 0
    with tempfile.TemporaryDirectory(dir=root.cache) as tmp:
        routes = Path(tmp) / "routes.rou.xml"
        write_routes(routes, site, scn, glosa=False)
        cmd = sumo_command(net, routes, scn)
        for _ in range(REPEATS):
            t0 = time.perf_counter()
            subprocess.run(cmd, check=True, capture_output=True)
            bare_s.append(time.perf_counter() - t0)
            run = run_episode(site, scn, ConstantController(2.6), root=root)  # +2.6 under the shield drives like IDM
            controlled_s.append(run.wall_s)
            decisions = run.decisions
    controlled, bare = min(controlled_s), min(bare_s)
    # The calls into SUMO, counted on a run of their own (counting costs time).
    from pipelines.sites.network import load_libsumo

    counting = CountingTraci(load_libsumo())
    run_episode(site, scn, ConstantController(2.6), root=root, sumo=counting)
    calls_per_step = sum(counting.calls.values()) / counting.calls["simulationStep"]
    mpc = MpcController()
    with_mpc = run_episode(site, scn, mpc, root=root)
    # The paper-sized CRR actor (2 x 256); its weights are untrained, its inference cost is the point.
    from models.crr import CRR, CRRConfig
    from models.inputs import NetworkInput
    from pipelines import features as F
    from pipelines.simulation.controllers.learned import PolicyController

    with tempfile.TemporaryDirectory(dir=root.cache) as tmp:
        inputs = NetworkInput.unguarded(F.STATE_NAMES, np.zeros(len(F.STATE_NAMES)), np.ones(len(F.STATE_NAMES)))
        ckpt = CRR(CRRConfig(), inputs).save(Path(tmp) / "crr.pt")
        with_policy = run_episode(site, scn, PolicyController(ckpt), root=root)
    solves = np.asarray(mpc.solve_times)
    return {"controlled_s": round(controlled, 3), "bare_sumo_s": round(bare, 3),
            "ratio": round(controlled / bare, 3), "traci_calls_per_step": round(calls_per_step, 2),
            "mpc_ms_per_decision": round(1000 * float(np.median(solves)), 3) if solves.size else None,
            "mpc_ms_per_decision_p95": round(1000 * float(np.quantile(solves, 0.95)), 3) if solves.size else None,
            "decisions": int(decisions), "mpc_run_s": round(with_mpc.wall_s, 3),
            "policy_ms_per_decision": round(1000 * with_policy.decision_time_s / max(with_policy.decisions, 1), 4),
            "policy_run_s": round(with_policy.wall_s, 3),
            "simulated_s": duration_s, "peak_rss_mb": round(peak_rss_mb(), 1)}
