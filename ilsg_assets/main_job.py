"""The main job: bring every asset up to date for every complete drop in `landing/`.

What `make run` and `ilsg run` do: make a synthetic drop first when `landing/` has none, add
a partition per drop, run each drop's partitioned assets (`drop_job`), then everything over
all drops (`chain_job`: dataset, tuning, training, experiments, report, warehouse). Runs go through the persistent instance, so they show in the
Dagster UI afterwards.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import dagster as dg

from ilsg_assets.defs.ingest.partitions import drops_partitions
from ilsg_assets.instance import instance_for
from pipelines.ingest import is_complete
from pipelines.paths import DataRoot
from pipelines.profiles import Profile

#: The console shows the assets' own INFO logs (counts, progress), not every engine event.
QUIET_CONSOLE = {"loggers": {"console": {"config": {"log_level": "INFO"}}}}
ALL_DROPS = "*"


@dataclass
class MainJobResult:
    drops: list[str]
    synthesized: str | None
    failed: dict[str, str] = field(default_factory=dict)
    run_ids: dict[str, str] = field(default_factory=dict)

    @property
    def success(self) -> bool:
        return not self.failed


def complete_drops(root: DataRoot) -> list[str]:
    if not root.landing.is_dir():
        return []
    return sorted(p.name for p in root.landing.iterdir()
                  if p.is_dir() and not p.name.startswith(".") and is_complete(p))


def _execute(job, instance, result: MainJobResult, key: str, profile: Profile, say, **kwargs) -> None:
    run = job.execute_in_process(instance=instance, raise_on_error=False, run_config=QUIET_CONSOLE,
                                 tags={"ilsg/profile": profile.name, "ilsg/trigger": "main_job"}, **kwargs)
    result.run_ids[key] = run.run_id
    if not run.success:
        errors = [e.step_failure_data.error for e in run.get_step_failure_events()]
        result.failed[key] = errors[0].message.strip() if errors and errors[0] else "run failed"
        say(f"    failed: {result.failed[key]}")


def _chain_up_to_date(instance: dg.DagsterInstance) -> bool:
    """The warehouse (the chain's last asset) was materialized after every drop's transitions and
    the dataset: a chain that failed half-way, or a drop run by the sensor since, is not up to date."""
    def last(key: str) -> float | None:
        event = instance.get_latest_materialization_event(dg.AssetKey(key))
        return event.timestamp if event else None

    warehouse = last("warehouse")
    inputs = [t for t in (last("mdp_transitions"), last("mdp_dataset")) if t is not None]
    return warehouse is not None and all(warehouse >= t for t in inputs)


def run_main_job(root: DataRoot, profile: Profile, defs: dg.Definitions,
                 synthesize: Callable[[str], None], say: Callable[[str], None] = print,
                 force: bool = False) -> MainJobResult:
    synthesized = None
    if not complete_drops(root):
        synthesized = f"synthetic_s{profile.synth_seed}"
        say(f"landing/ has no drop: generating {synthesized} ({profile.synth_minutes:g} min) ...")
        synthesize(synthesized)
    drops = complete_drops(root)
    instance = instance_for(root)
    known = set(instance.get_dynamic_partitions(drops_partitions.name))
    missing = [d for d in drops if d not in known]
    if missing:
        instance.add_dynamic_partitions(drops_partitions.name, missing)
    result = MainJobResult(drops=drops, synthesized=synthesized)
    drop_job = defs.resolve_job_def("drop_job")
    # A drop whose partitions are all there is not recomputed: a new drop costs only its own work.
    done = instance.get_materialized_partitions(dg.AssetKey("mdp_transitions"))
    todo = [d for d in drops if d not in done]
    for drop in drops:
        if drop in done:
            say(f"drop {drop}: up to date")
    for i, drop in enumerate(todo, 1):
        say(f"[{i}/{len(todo)}] drop {drop}: materializing {drop_job.name} ...")
        _execute(drop_job, instance, result, drop, profile, say, partition_key=drop)
    if not todo and _chain_up_to_date(instance) and not force:
        say("no new drop and the chain is up to date: nothing to run (--force re-runs it)")
    elif len(result.failed) < len(drops):
        say("over all drops: materializing chain_job (dataset, tuning, training, experiments, report, warehouse) ...")
        _execute(defs.resolve_job_def("chain_job"), instance, result, ALL_DROPS, profile, say)
    return result
