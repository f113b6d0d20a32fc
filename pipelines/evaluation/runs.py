"""Evaluation runs: episodes of (method, scenario, seed) in a process pool, written as parquet.

libsumo holds one simulation per process, so episodes run in worker processes (spawned, so a
parent that has libsumo loaded is never forked). Each episode is deterministic per seed.
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing as mp
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, replace
from pathlib import Path

import polars as pl

from pipelines import metrics
from pipelines.atomic import write_atomic
from pipelines.simulation.controllers import make_controller
from pipelines.simulation.faults import FaultConfig
from pipelines.paths import DataRoot
from pipelines.schemas import EVALUATION_TABLES
from pipelines.profiles import Profile
from pipelines.simulation.scenario import ScenarioConfig
from pipelines.simulation.harness import VEHICLE_COLUMNS, run_episode
from pipelines.sites import DEFAULT_SITE, get_site
from pipelines.worker_process import start_worker

#: The episode keys' types in every table (`schemas._EpisodeKeys`): the same in each, whatever the literal.
KEY_DTYPES = {"eval_id": pl.String, "method": pl.String, "mpr": pl.Float64, "volume": pl.String, "seed": pl.Int64,
              "variant": pl.String, "fault": pl.String}
STEP_COLUMNS = ["eval_id", "method", "mpr", "volume", "seed", "variant", "fault", "veh_id", "is_cav", "t_s",
                "lane", "d", "v", "a", "jerk", "gap", "ttc", "time_headway", "phase", "leader_id", "controlled", "ood",
                "shield_cut"]


@dataclass(frozen=True)
class EpisodeSpec:
    #: What `make_controller` builds: idm, glosa, mpc, policy:VERSION …
    method: str
    scenario: ScenarioConfig
    fault: FaultConfig = FaultConfig()
    site: str = DEFAULT_SITE
    #: The name results carry in their `method` column ("crr" for "policy:crr-v3"); default `method`.
    label: str = ""

    @property
    def method_name(self) -> str:
        return self.label or self.method

    @property
    def eval_id(self) -> str:
        key = json.dumps({"method": self.method, "label": self.method_name, "scenario": self.scenario.as_dict(),
                          "fault": self.fault.as_dict(), "site": self.site}, sort_keys=True)
        return hashlib.sha256(key.encode()).hexdigest()[:12]


@dataclass
class EvaluationResult:
    steps: pl.DataFrame
    #: One row per vehicle of the study approach per episode (`simulation.VEHICLE_COLUMNS` + keys).
    vehicles: pl.DataFrame
    episodes: pl.DataFrame
    collisions: pl.DataFrame
    #: One row per episode: the controller's decisions and time, the episode's window and zone.
    decisions: pl.DataFrame

    def summary(self, by: list[str] | None = None) -> pl.DataFrame:
        by = by or ["method", "mpr", "volume", "variant", "fault", "is_cav"]
        return metrics.summarize(self.steps, self.vehicles, self.collisions, self.decisions, by)


def _run(spec: EpisodeSpec, home: str) -> dict:
    """Worker: one episode, returned as plain tables (picklable)."""
    root = DataRoot.resolve(home)
    site = get_site(spec.site)
    res = run_episode(site, spec.scenario, make_controller(spec.method, root), spec.fault,
                      root, method=spec.method)
    keys = {"eval_id": spec.eval_id, "method": spec.method_name, "mpr": spec.scenario.mpr,
            "volume": spec.scenario.volume, "seed": spec.scenario.seed, "variant": spec.scenario.variant,
            "fault": spec.fault.name}
    steps = res.steps.with_columns(*[pl.lit(v, dtype=KEY_DTYPES[k]).alias(k) for k, v in keys.items()]).select(STEP_COLUMNS)
    vehicles = res.vehicles.with_columns(*[pl.lit(v, dtype=KEY_DTYPES[k]).alias(k) for k, v in keys.items()]).select(
        *keys, *VEHICLE_COLUMNS)
    coll = pl.DataFrame(res.collisions, schema={"t_s": pl.Float64, "collider": pl.String, "victim": pl.String,
                                                "type": pl.String, "lane": pl.String})
    coll = coll.with_columns(*[pl.lit(v, dtype=KEY_DTYPES[k]).alias(k) for k, v in keys.items()])
    scn = spec.scenario
    dec = pl.DataFrame([{**keys, "controller": spec.method, "decisions": res.decisions, "decision_time_s": res.decision_time_s,
                         "wall_s": res.wall_s, "sim_s": res.sim_s, "evaluated_s": scn.duration_s - scn.warmup_s,
                         "warmup_s": scn.warmup_s, "duration_s": scn.duration_s, "step_s": scn.step_s,
                         "zone_start_m": res.meta["zone_start_m"], "approach_length_m": res.meta["approach_length_m"],
                         "free_speed_mps": site.speed_limit_mps, "cycle_s": site.cycle_s}])
    return {"steps": steps, "vehicles": vehicles, "collisions": coll, "decisions": dec}


def evaluate(specs: list[EpisodeSpec], root: DataRoot, workers: int = 1,
             progress: Callable[[int, int], None] | None = None) -> EvaluationResult:
    """Run every episode (in `workers` processes when more than one) and gather the tables."""
    parts = []
    if workers <= 1 or len(specs) <= 1:
        for i, spec in enumerate(specs, 1):
            parts.append(_run(spec, str(root.home)))
            if progress:
                progress(i, len(specs))
    else:
        with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"),
                                 initializer=start_worker) as pool:
            futures = [pool.submit(_run, spec, str(root.home)) for spec in specs]
            for i, fut in enumerate(futures, 1):
                parts.append(fut.result())
                if progress:
                    progress(i, len(specs))
    steps = pl.concat([p["steps"] for p in parts])
    vehicles = pl.concat([p["vehicles"] for p in parts])
    collisions = pl.concat([p["collisions"] for p in parts], how="diagonal_relaxed")
    decisions = pl.concat([p["decisions"] for p in parts])
    episodes = metrics.summarize(steps, vehicles, collisions, decisions, [*metrics.KEYS, "is_cav"])
    return EvaluationResult(steps, vehicles, episodes, collisions, decisions)


def write_evaluation(out_dir: Path, result: EvaluationResult) -> dict[str, Path]:
    """steps, vehicles, episodes, summary, collisions and decisions as parquet, atomically each,
    each checked first against its pandera model (`schemas.EVALUATION_TABLES`)."""
    out_dir = Path(out_dir)
    tables = {"steps": result.steps, "vehicles": result.vehicles, "episodes": result.episodes, "summary": result.summary(),
              "collisions": result.collisions, "decisions": result.decisions}
    paths = {}
    for name, df in tables.items():
        EVALUATION_TABLES[name].validate(df, lazy=True)
        paths[name] = write_atomic(out_dir / f"{name}.parquet", lambda tmp, df=df: df.write_parquet(tmp))
    return paths


def base_scenario(profile: Profile, zone_start_m: float | None = None) -> ScenarioConfig:
    """Every experiment's and the gate's episode: the profile's duration and warm-up, the control
    zone of the policies' data (`pipelines.support`; None: the site's field of view), MPR 1 at
    medium volume unless a grid says otherwise. Every method of a run is measured over one zone."""
    return ScenarioConfig(duration_s=profile.eval_duration_s, warmup_s=profile.eval_warmup_s,
                          zone_start_m=zone_start_m)


def scenario_grid(methods: list[str] | dict[str, str], mprs: list[float], volumes: list[str], seeds: int,
                  base: ScenarioConfig, fault: FaultConfig = FaultConfig()) -> list[EpisodeSpec]:
    """Every method × MPR × volume × seed; `methods` maps label → controller where they differ."""
    named = methods if isinstance(methods, dict) else {m: m for m in methods}
    return [EpisodeSpec(m, replace(base, mpr=p, volume=v, seed=s), fault, label=label)
            for label, m in named.items() for p in mprs for v in volumes for s in range(seeds)]

