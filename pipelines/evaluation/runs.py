"""Evaluation runs: episodes of (method, scenario, seed) in a process pool, written as parquet.

libsumo holds one simulation per process, so episodes run in worker processes (spawned, so a
parent that has libsumo loaded is never forked). Each episode is deterministic per seed.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import multiprocessing as mp
import os
import shutil
import socket
import tempfile
import time
import weakref
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field, replace
from pathlib import Path

import pandera.errors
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
#: The groups of the `episodes` table: each episode and vehicle class.
EPISODE_BY = [*metrics.KEYS, "is_cav"]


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


#: In each spool, the file its process holds an exclusive flock on while it lives.
OWNER_LOCK = ".owner.lock"
#: A spool without its lock file (code before it, or one being made) is judged by age and pid only past this.
_UNLOCKED_GRACE_S = 60.0


class Spool:
    """A folder under the data root's cache where an evaluation's steps wait, one parquet file per
    episode, from the worker that ran the episode until they are written: the process that asked
    for the episodes never holds them all (README "Evaluation in SUMO"). Removed when the
    `EvaluationResult` holding it goes (or at exit); one left by a process that died is removed by
    the next evaluation. Whether its process lives is told by a lock it holds (`OWNER_LOCK`), which
    the kernel drops when the process ends (kill -9 included): not by its pid, which another
    container sharing the data root and the host's name could hold for another process."""

    def __init__(self, root: DataRoot):
        base = root.cache / "evaluations"
        base.mkdir(parents=True, exist_ok=True)
        _remove_orphans(base)
        self.path = Path(tempfile.mkdtemp(prefix=f"{socket.gethostname()}-{os.getpid()}-", dir=base))
        lock = open(self.path / OWNER_LOCK, "w")
        fcntl.flock(lock, fcntl.LOCK_EX)
        self._finalizer = weakref.finalize(self, _remove, self.path, lock)

    def file(self, index: int) -> Path:
        return self.path / f"{index:06d}.parquet"


def _remove(path: Path, lock) -> None:
    shutil.rmtree(path, ignore_errors=True)
    lock.close()


def _remove_orphans(base: Path) -> None:
    """Spools whose process is gone: their lock is free. One without a lock file (older code) is an
    orphan once it is a minute old and named `host-pid-random` for this host and a dead pid."""
    for old in base.iterdir():
        lock = old / OWNER_LOCK
        if lock.exists():
            try:
                with open(lock, "a") as f:
                    try:
                        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
                    except BlockingIOError:
                        continue  # its process lives
                    shutil.rmtree(old, ignore_errors=True)
            except FileNotFoundError:
                pass  # removed meanwhile
            continue
        host, pid, _ = (old.name.rsplit("-", 2) + ["", ""])[:3]
        try:
            young = time.time() - old.stat().st_mtime < _UNLOCKED_GRACE_S
        except FileNotFoundError:
            continue
        if not young and host == socket.gethostname() and pid.isdigit() and not _alive(int(pid)):
            shutil.rmtree(old, ignore_errors=True)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # alive, another user's
        pass
    return True


@dataclass
class EvaluationResult:
    #: One row per vehicle-step (`STEP_COLUMNS`), lazy: on disk in the spool where `evaluate` made
    #: it, read a part at a time by the summaries and the writing (`step_rows` counts them).
    steps: pl.LazyFrame
    #: One row per vehicle of the study approach per episode (`simulation.VEHICLE_COLUMNS` + keys).
    vehicles: pl.DataFrame
    episodes: pl.DataFrame
    collisions: pl.DataFrame
    #: One row per episode: the controller's decisions and time, the episode's window and zone.
    decisions: pl.DataFrame
    #: Where `steps` lies (None for steps in memory); the result keeps it while it lives.
    spool: Spool | None = field(default=None, repr=False, compare=False)

    #: The tables `write_evaluation` writes beside the summary (`schemas.EVALUATION_TABLES`).
    TABLES = ("steps", "vehicles", "episodes", "collisions", "decisions")

    @property
    def step_rows(self) -> int:
        return metrics.rows(self.steps)

    def summary(self, by: list[str] | None = None) -> pl.DataFrame:
        by = by or ["method", "mpr", "volume", "variant", "fault", "is_cav"]
        return metrics.summarize(self.steps, self.vehicles, self.collisions, self.decisions, by)

    def map(self, f: Callable[[pl.DataFrame | pl.LazyFrame], pl.DataFrame | pl.LazyFrame]) -> "EvaluationResult":
        """The same evaluation with `f` applied to each table (a filter, a relabelling), on the same spool."""
        return EvaluationResult(*(f(getattr(self, t)) for t in self.TABLES), spool=self.spool)


def _run(spec: EpisodeSpec, home: str, steps_file: str) -> dict:
    """Worker: one episode; its steps written to `steps_file`, the rest returned as plain tables
    (picklable), with the episode's own rows of `episodes`."""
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
    # The `episodes` table takes each episode alone (`metrics.episode_parts`), so its rows are made here.
    episodes = metrics.summarize(steps, vehicles, coll, dec, EPISODE_BY)
    steps.write_parquet(steps_file)
    return {"vehicles": vehicles, "collisions": coll, "decisions": dec, "episodes": episodes}


def evaluate(specs: list[EpisodeSpec], root: DataRoot, workers: int = 1,
             progress: Callable[[int, int], None] | None = None) -> EvaluationResult:
    """Run every episode (in `workers` processes when more than one) and gather the tables; the
    steps stay on disk in a `Spool`, one file per episode in the order of `specs`."""
    if not specs:
        raise ValueError("evaluate: no episodes to run")
    spool = Spool(root)
    files = [str(spool.file(i)) for i in range(len(specs))]
    parts = []
    if workers <= 1 or len(specs) <= 1:
        for i, spec in enumerate(specs, 1):
            parts.append(_run(spec, str(root.home), files[i - 1]))
            if progress:
                progress(i, len(specs))
    else:
        with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"),
                                 initializer=start_worker) as pool:
            futures = [pool.submit(_run, spec, str(root.home), f) for spec, f in zip(specs, files)]
            for i, fut in enumerate(futures, 1):
                parts.append(fut.result())
                if progress:
                    progress(i, len(specs))
    vehicles = pl.concat([p["vehicles"] for p in parts])
    collisions = pl.concat([p["collisions"] for p in parts], how="diagonal_relaxed")
    decisions = pl.concat([p["decisions"] for p in parts])
    episodes = metrics.join_parts([p["episodes"] for p in parts], EPISODE_BY)
    return EvaluationResult(pl.scan_parquet(files), vehicles, episodes, collisions, decisions, spool=spool)


def write_evaluation(out_dir: Path, result: EvaluationResult) -> dict[str, Path]:
    """steps, vehicles, episodes, summary, collisions and decisions as parquet, atomically each,
    every one checked first against its pandera model (`schemas.EVALUATION_TABLES`), so a table
    that fails writes none; the steps are checked an episode at a time and streamed from the
    spool into one file."""
    out_dir = Path(out_dir)
    _check_steps(result)
    tables = {t: getattr(result, t) for t in result.TABLES if t != "steps"} | {"summary": result.summary()}
    for name, df in tables.items():
        EVALUATION_TABLES[name].validate(df, lazy=True)
    paths = {"steps": write_atomic(out_dir / "steps.parquet", lambda tmp: result.steps.sink_parquet(tmp))}
    for name, df in tables.items():
        paths[name] = write_atomic(out_dir / f"{name}.parquet", lambda tmp, df=df: df.write_parquet(tmp))
    return paths


def _check_steps(result: EvaluationResult) -> None:
    """The steps against their model an episode at a time (the checks are row by row), the
    episode named in the error's note."""
    model, seen = EVALUATION_TABLES["steps"], 0
    for ids, part in metrics.steps_of(result.steps, metrics.episode_parts(result.decisions, ["eval_id"]) or []):
        try:
            model.validate(part, lazy=True)
        except pandera.errors.SchemaErrors as e:
            row = result.decisions.filter(pl.col("eval_id") == ids[0]).row(0, named=True)
            e.add_note(f"in the steps of episode {ids[0]} ({row['method']}, mpr {row['mpr']:g}, {row['volume']}, "
                       f"seed {row['seed']}, variant {row['variant']}, fault {row['fault']})")
            raise
        seen += part.height
    if seen != result.step_rows:  # steps of an episode `decisions` does not name
        model.validate(result.steps.collect(), lazy=True)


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

