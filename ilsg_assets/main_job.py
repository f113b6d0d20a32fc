"""The main job: bring every asset up to date for every complete drop in `landing/`.

What `make run` and `ilsg run` do: make a synthetic drop first when `landing/` has none, add
a partition per drop, run each drop's partitioned assets (`drop_job`), then everything over
all drops (`chain_job`: dataset, tuning, training, experiments, report, warehouse). Runs go through the persistent instance, so they show in the
Dagster UI afterwards.

The guarantees (README "Guarantees"): one writer per data root (the whole job holds
`pipelines.writer_lock`; a second `ilsg run` is refused, naming the first); runs left unfinished
by a killed process are marked failed first; a drop that cannot be ingested, or an ingested drop
whose files changed, is reported and set aside, while the other drops and the chain still come up
to date, and nothing that is done is run again. `replace_drop` is the one way to change a drop.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import dagster as dg

from ilsg_assets.defs.ingest.partitions import drops_partitions
from ilsg_assets.instance import fail_orphaned_runs, instance_for, process_tags
from pipelines.drops.ingest import DropChangedError, HashCache, check_unchanged, lake_hashes, scan_landing
from pipelines.experiments import computed_by_other_code
from pipelines.paths import DataRoot, code_version
from pipelines.profiles import Profile
from pipelines.worker_process import keep_sigterm
from pipelines.writer_lock import one_writer

#: The console shows the assets' own INFO logs (counts, progress), not every engine event.
QUIET_CONSOLE = {"loggers": {"console": {"config": {"log_level": "INFO"}}}}
ALL_DROPS = "*"
WAREHOUSE = dg.AssetKey("warehouse")


@dataclass
class MainJobResult:
    drops: list[str]
    synthesized: str | None
    #: drop (or ALL_DROPS for the chain) -> why it failed or was set aside
    failed: dict[str, str] = field(default_factory=dict)
    run_ids: dict[str, str] = field(default_factory=dict)
    #: runs found unfinished with their process gone, marked failed before anything ran
    orphaned_runs: list[str] = field(default_factory=list)

    @property
    def success(self) -> bool:
        return not self.failed


def complete_drops(root: DataRoot) -> list[str]:
    return scan_landing(root.landing).complete


def _execute(job, instance, result: MainJobResult, key: str, profile: Profile, say, *, run_config=None,
             tags=None, **kwargs) -> bool:
    config = {**QUIET_CONSOLE, **(run_config or {})}
    with keep_sigterm():  # Dagster may leave SIGTERM ignored (pipelines/worker_process.py)
        run = job.execute_in_process(instance=instance, raise_on_error=False, run_config=config,
                                     tags={"ilsg/profile": profile.name, "ilsg/trigger": "main_job",
                                           **process_tags(), **(tags or {})}, **kwargs)
    result.run_ids[key] = run.run_id
    if not run.success:
        errors = [e.step_failure_data.error for e in run.get_step_failure_events()]
        descriptions = [e.step_failure_data.user_failure_data for e in run.get_step_failure_events()]
        message = next((d.description for d in descriptions if d is not None and d.description), None)
        result.failed[key] = (message or (errors[0].message if errors and errors[0] else "run failed")).strip()
        say(f"    failed: {result.failed[key]}")
    return run.success


def _short(version: str) -> str:
    """A commit as `code_version` gives it, its sha cut to 12 characters ('…+dirty' kept)."""
    sha, plus, dirty = version.partition("+")
    return sha[:12] + plus + dirty


def _chain_up_to_date(instance: dg.DagsterInstance) -> bool:
    """The warehouse (the chain's last asset) was materialized after every drop's transitions and
    the dataset: a chain that failed half-way, or a drop run by the sensor since, is not up to date."""
    def last(key: str) -> float | None:
        event = instance.get_latest_materialization_event(dg.AssetKey(key))
        return event.timestamp if event else None

    warehouse = last("warehouse")
    inputs = [t for t in (last("mdp_transitions"), last("mdp_dataset")) if t is not None]
    return warehouse is not None and all(warehouse >= t for t in inputs)


def _prepare(root: DataRoot, say) -> tuple[dg.DagsterInstance, list[str]]:
    instance = instance_for(root)
    orphans = fail_orphaned_runs(instance)
    for run_id in orphans:
        say(f"run {run_id}: its process is gone (killed?), marked failed")
    return instance, orphans


def _refresh_warehouse(defs: dg.Definitions, instance, result: MainJobResult, profile: Profile, say) -> None:
    """Reload the warehouse alone, so that its lineage shows a drop's change as soon as it is found."""
    if WAREHOUSE not in set(defs.resolve_all_asset_keys()) or instance.get_latest_materialization_event(WAREHOUSE) is None:
        return
    job = defs.resolve_implicit_job_def_def_for_assets([WAREHOUSE])
    say("a drop changed: reloading the warehouse so that its lineage shows it ...")
    _execute(job, instance, result, "warehouse", profile, say, asset_selection=[WAREHOUSE])


def run_main_job(root: DataRoot, profile: Profile, defs: dg.Definitions,
                 synthesize: Callable[[str], None], say: Callable[[str], None] = print,
                 force: bool = False) -> MainJobResult:
    """The main job under the data root's writer lock (raises `DataRootBusy` if another writer has it)."""
    with one_writer(root, "ilsg run"):
        instance, orphans = _prepare(root, say)
        synthesized = None
        if not complete_drops(root):
            synthesized = f"synthetic_s{profile.synth_seed}"
            say(f"landing/ has no drop: generating {synthesized} ({profile.synth_minutes:g} min) ...")
            synthesize(synthesized)
        scan = scan_landing(root.landing)
        result = MainJobResult(drops=sorted([*scan.complete, *scan.refused]), synthesized=synthesized,
                               orphaned_runs=orphans)
        for name, why in scan.refused.items():
            result.failed[name] = why
            say(f"drop {name}: refused, set aside: {why}")
        for name in scan.incomplete:
            say(f"{name}: no drop.json yet (an incomplete drop): not run")
        # Immutability: every ingested drop against the lake's hashes.
        cache = HashCache.of(root)
        changed = []
        for drop in scan.complete:
            try:
                check_unchanged(root, drop, cache)
            except DropChangedError as e:
                changed.append(drop)
                result.failed[drop] = str(e)
                say(f"drop {drop}: REFUSED, it changed after it was ingested: {e}")
        cache.save()
        drops = [d for d in scan.complete if d not in result.failed]
        known = set(instance.get_dynamic_partitions(drops_partitions.name))
        missing = [d for d in drops if d not in known]
        if missing:
            instance.add_dynamic_partitions(drops_partitions.name, missing)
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
        new = [d for d in todo if d not in result.failed]
        in_lake = [d for d in scan.complete if d in done or d in new or lake_hashes(root, d) is not None]
        chain_ran = False
        if not in_lake:
            say("no drop is in the lake: nothing to run over all drops")
        elif not new and not force and _chain_up_to_date(instance):
            say("no new drop and the chain is up to date: nothing to run (--force re-runs it)")
            stale = computed_by_other_code(root)
            if stale:
                versions = ", ".join(sorted({_short(v) for v in stale.values()}))
                say(f"  note: {len(stale)} experiment(s) ({', '.join(stale)}) were computed by other code ({versions}; "
                    f"this checkout is {_short(code_version())}): their metrics are that code's. "
                    "`ilsg run --force` recomputes the chain with this one")
        else:
            say("over all drops: materializing chain_job (dataset, tuning, training, experiments, report, warehouse) ...")
            _execute(defs.resolve_job_def("chain_job"), instance, result, ALL_DROPS, profile, say)
            chain_ran = True
        if changed and not chain_ran:
            _refresh_warehouse(defs, instance, result, profile, say)
        return result


def replace_drop(root: DataRoot, profile: Profile, defs: dg.Definitions, drop_id: str,
                 say: Callable[[str], None] = print) -> MainJobResult:
    """Replace an ingested drop on purpose: re-ingest `landing/<drop_id>/` as it is now (its new
    sha256 in the lake), rebuild its transitions, then everything over all drops, so that the
    dataset, the models, the experiments and the warehouse's lineage carry the new hashes."""
    with one_writer(root, f"ilsg replace-drop {drop_id}"):
        instance, orphans = _prepare(root, say)
        result = MainJobResult(drops=[drop_id], synthesized=None, orphaned_runs=orphans)
        before = lake_hashes(root, drop_id)
        if before is None:
            result.failed[drop_id] = (f"drop {drop_id!r} is not in the lake: there is nothing to replace "
                                      "(`ilsg run` ingests a new drop)")
            say(result.failed[drop_id])
            return result
        say(f"replacing drop {drop_id}: sha256 in the lake now {before}")
        if drop_id not in set(instance.get_dynamic_partitions(drops_partitions.name)):
            instance.add_dynamic_partitions(drops_partitions.name, [drop_id])
        config = {"ops": {"raw_drop": {"config": {"replace": True}}}}
        if not _execute(defs.resolve_job_def("drop_job"), instance, result, drop_id, profile, say,
                        partition_key=drop_id, run_config=config, tags={"ilsg/replace_drop": drop_id}):
            return result
        say(f"drop {drop_id}: re-ingested, sha256 {lake_hashes(root, drop_id)}")
        say("over all drops: materializing chain_job (dataset, tuning, training, experiments, report, warehouse) ...")
        _execute(defs.resolve_job_def("chain_job"), instance, result, ALL_DROPS, profile, say)
        return result
