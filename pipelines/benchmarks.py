"""Benchmarks: each stage's time next to its floor, measured in the same run, reported as a ratio."""

from __future__ import annotations

import resource
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
import polars as pl

from pipelines import citysim
from pipelines.ingest import read_drop
from pipelines.lake import write_partition
from pipelines.mdp import build_transitions
from pipelines.paths import DataRoot
from pipelines.synth import SynthConfig, synthesize_drop


#: The simulation benchmark's control zone (m before the stop line): longer than the 400 m approach.
BENCH_ZONE_M = 1000.0


def bench_drop(root: DataRoot, minutes: float, seed: int = 1) -> Path:
    """A synthetic drop of that length, made once and kept in the cache for later benchmark runs."""
    drop = root.cache / "bench" / f"bench_{minutes:g}min_s{seed}"
    if not (drop / citysim.DROP_META_FILE).exists():
        synthesize_drop(drop, SynthConfig(minutes=minutes, seed=seed), root)
    return drop


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _floor(csv: Path, scratch: Path) -> float:
    """The floor of any stage that starts from a drop: read its CSV with polars, write it as parquet."""
    t0 = time.perf_counter()
    pl.read_csv(csv).write_parquet(scratch / "floor.parquet", compression="zstd")
    return time.perf_counter() - t0


def bench_ingest(root: DataRoot, minutes: float = 10.0) -> dict[str, float | int]:
    """Reading + validating + writing a drop's lake tables vs reading its CSV and writing parquet."""
    drop = bench_drop(root, minutes)
    csv = drop / citysim.TRAJECTORIES_FILE
    pl.read_csv(csv).head(1)  # warm the page cache, so neither side pays the disk
    with tempfile.TemporaryDirectory(dir=root.cache) as tmp:
        floor_s = _floor(csv, Path(tmp))
        scratch = DataRoot(Path(tmp) / "home")
        t0 = time.perf_counter()
        parsed = read_drop(drop)
        write_partition(scratch, "raw_trajectories", parsed.meta.drop_id, parsed.trajectories)
        write_partition(scratch, "raw_signal_timing", parsed.meta.drop_id, parsed.signal_timing)
        ingest_s = time.perf_counter() - t0
        shutil.rmtree(scratch.home, ignore_errors=True)
    return {"ingest_s": round(ingest_s, 3), "floor_s": round(floor_s, 3),
            "ratio": round(ingest_s / floor_s, 3), "rows": parsed.trajectories.height,
            "minutes": minutes, "peak_rss_mb": round(peak_rss_mb(), 1)}


def bench_mdp(root: DataRoot, minutes: float = 60.0) -> dict[str, float | int]:
    """`ilsg mdp` on a drop (read, validate, build, write the transitions) vs the floor on the same drop."""
    drop = bench_drop(root, minutes)
    csv = drop / citysim.TRAJECTORIES_FILE
    pl.read_csv(csv).head(1)  # warm the page cache
    with tempfile.TemporaryDirectory(dir=root.cache) as tmp:
        floor_s = _floor(csv, Path(tmp))
        t0 = time.perf_counter()
        parsed = read_drop(drop)
        build = build_transitions(parsed.trajectories, parsed.signal_timing, parsed.meta)
        build.transitions.write_parquet(Path(tmp) / "mdp.parquet", compression="zstd")
        mdp_s = time.perf_counter() - t0
    return {"mdp_s": round(mdp_s, 3), "floor_s": round(floor_s, 3), "ratio": round(mdp_s / floor_s, 3),
            "rows": build.transitions.height, "raw_rows": parsed.trajectories.height,
            "episodes": build.transitions["episode_id"].n_unique(), "minutes": minutes,
            "peak_rss_mb": round(peak_rss_mb(), 1)}


REPEATS = 5


def bench_sim(root: DataRoot, duration_s: float = 600.0, seed: int = 1) -> dict[str, float | int | None]:
    """A controlled SUMO run (every CAV observed, decided for and driven through the safety law,
    every vehicle-step recorded; the controller a constant, so that the harness is what is
    timed) next to the plain `sumo` binary on the same network, routes and seed; then the same
    run with the MPC, for its per-decision times."""
    import subprocess

    from pipelines.controllers import ConstantController
    from pipelines.controllers.mpc import MpcController
    from pipelines.scenario import ScenarioConfig, write_routes
    from pipelines.simulation import run_episode, sumo_command
    from pipelines.sites import get_site
    from pipelines.sumo_network import build_network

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
    mpc = MpcController()
    with_mpc = run_episode(site, scn, mpc, root=root)
    # The paper-sized CRR actor (2 x 256); its weights are untrained, its inference cost is the point.
    from models.crr import CRR, CRRConfig
    from models.inputs import NetworkInput
    from pipelines import features as F
    from pipelines.controllers.policy import PolicyController

    with tempfile.TemporaryDirectory(dir=root.cache) as tmp:
        inputs = NetworkInput.unguarded(F.STATE_NAMES, np.zeros(len(F.STATE_NAMES)), np.ones(len(F.STATE_NAMES)))
        ckpt = CRR(CRRConfig(), inputs).save(Path(tmp) / "crr.pt")
        with_policy = run_episode(site, scn, PolicyController(ckpt), root=root)
    solves = np.asarray(mpc.solve_times)
    return {"controlled_s": round(controlled, 3), "bare_sumo_s": round(bare, 3),
            "ratio": round(controlled / bare, 3),
            "mpc_ms_per_decision": round(1000 * float(np.median(solves)), 3) if solves.size else None,
            "mpc_ms_per_decision_p95": round(1000 * float(np.quantile(solves, 0.95)), 3) if solves.size else None,
            "decisions": int(decisions), "mpc_run_s": round(with_mpc.wall_s, 3),
            "policy_ms_per_decision": round(1000 * with_policy.decision_time_s / max(with_policy.decisions, 1), 4),
            "policy_run_s": round(with_policy.wall_s, 3),
            "simulated_s": duration_s, "peak_rss_mb": round(peak_rss_mb(), 1)}
