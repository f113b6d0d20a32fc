"""The main job: bring every asset up to date for every complete drop in `landing/`.

What `make run` and `ilsg run` do: make a synthetic drop first when `landing/` has none, add
a partition per drop, run each drop's partitioned assets (`drop_job`), then the assets over
all drops (`dataset_job`). Runs go through the persistent instance, so they show in the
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


def run_main_job(root: DataRoot, profile: Profile, defs: dg.Definitions,
                 synthesize: Callable[[str], None], say: Callable[[str], None] = print) -> MainJobResult:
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
    for i, drop in enumerate(drops, 1):
        say(f"[{i}/{len(drops)}] drop {drop}: materializing {drop_job.name} ...")
        _execute(drop_job, instance, result, drop, profile, say, partition_key=drop)
    if len(result.failed) < len(drops):
        say("over all drops: materializing dataset_job ...")
        _execute(defs.resolve_job_def("dataset_job"), instance, result, ALL_DROPS, profile, say)
    return result
