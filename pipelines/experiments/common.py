"""What every experiment shares: its inputs (handed over by the graph: the dataset, the champion
and the policies' versions — an experiment never looks them up itself), where its results live
(`lake/experiments/<name>/`: the evaluation tables, then `run.json` last) and how it runs its SUMO
episodes.

An experiment is one module of this package with an `EXPERIMENT` (`Experiment`): its name and
title, `run(inputs)` — the SUMO runs it is, written to its folder — and `report(...)` — its report
section (tables and figures). `pipelines.experiments.EXPERIMENTS` lists them in the paper's order.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

import polars as pl

from pipelines.atomic import write_atomic, write_text_atomic
from pipelines.drops.dataset import Dataset
from pipelines.drops.mdp import MdpConfig
from pipelines.evaluation.runs import EpisodeSpec, EvaluationResult, base_scenario, evaluate, write_evaluation
from pipelines.code_versions import code_fingerprint
from pipelines.paths import DataRoot, code_version
from pipelines.profiles import Profile
from pipelines.reports.document import Section


@dataclass(frozen=True)
class Inputs:
    """What the graph hands an experiment."""

    root: DataRoot
    profile: Profile
    #: The dataset the policies learned from: its control zone, its drops, its validation states.
    dataset: Dataset
    #: The CRR version the promotion gate made champion: the one the experiments evaluate as `crr`.
    champion: str
    #: Learned method → registered version (E1's baselines BC, BCQ, TD3; `crr` is the champion).
    policies: dict[str, str] = field(default_factory=dict)
    #: A log line (a Dagster log in the assets, print elsewhere).
    log: Callable[[str], None] = print

    @property
    def mdp(self) -> MdpConfig:
        """The MDP the dataset was built with (E3 and E4 build their variants from it)."""
        return MdpConfig.from_dict(self.dataset.manifest["mdp_config"])

    @property
    def zone(self) -> dict:
        """The control zone of the policies' data: every method of every experiment is driven and measured there."""
        return self.dataset.manifest["control_zone"]

    def scenario(self):
        return base_scenario(self.profile, self.zone["start_m"])


@dataclass
class Outcome:
    """An experiment's folder and what its run.json says."""

    name: str
    path: Path
    run: dict
    result: EvaluationResult | None = None
    tables: dict[str, pl.DataFrame] = field(default_factory=dict)


@dataclass(frozen=True)
class Experiment:
    name: str
    #: The paper's figures and tables it reproduces.
    title: str
    run: Callable[[Inputs], Outcome]
    report: Callable[[Path, Path, Path | None], Section]


def experiment_dir(root: DataRoot, name: str) -> Path:
    return root.lake / "experiments" / name


def run_episodes(inputs: Inputs, specs: list[EpisodeSpec], what: str) -> EvaluationResult:
    """The experiment's SUMO episodes in the profile's worker processes, with progress in tenths."""
    prof = inputs.profile
    inputs.log(f"{what}: {len(specs)} SUMO episodes of {prof.eval_duration_s:g} s in {prof.eval_workers} workers")
    step = max(1, len(specs) // 10)

    def progress(done: int, total: int) -> None:
        if done % step == 0 or done == total:
            inputs.log(f"{what}: {done}/{total} episodes")

    return evaluate(specs, inputs.root, workers=prof.eval_workers, progress=progress)


def method_run(controller: str, version: str | None) -> dict:
    return {"controller": controller, "model_version": version}


def finish(inputs: Inputs, name: str, run: dict, result: EvaluationResult | None = None,
           tables: dict[str, pl.DataFrame] | None = None) -> Outcome:
    """Write the experiment: its tables (each atomically), then run.json last — a reader that finds
    run.json finds a complete experiment; a re-run replaces everything. run.json records the
    profile, the code version and fingerprint, the scenario and the control zone beside what `run` says."""
    out = experiment_dir(inputs.root, name)
    if result is not None:
        write_evaluation(out, result)
    for table, df in (tables or {}).items():
        write_atomic(out / f"{table}.parquet", lambda tmp, df=df: df.write_parquet(tmp))
    meta = {"experiment": name, "code_version": code_version(), "code_fingerprint": code_fingerprint(),
            "profile": inputs.profile.name,
            "created_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
            "control_zone": inputs.zone, "scenario": inputs.scenario().as_dict(), "seeds": inputs.profile.eval_seeds,
            **run}
    write_text_atomic(out / "run.json", json.dumps(meta, indent=2, sort_keys=True, default=str))
    return Outcome(name, out, meta, result, dict(tables or {}))


def read_run(root: DataRoot, name: str) -> dict:
    path = experiment_dir(root, name) / "run.json"
    if not path.exists():
        raise FileNotFoundError(f"experiment {name} has not run: no {path}")
    return json.loads(path.read_text())
