"""The landing sensor: each new complete drop folder becomes a partition and one run."""

import hashlib
import json

import dagster as dg

from ilsg_assets.defs.ingest.assets import RAW_TRAJECTORIES
from ilsg_assets.defs.ingest.partitions import drops_partitions
from ilsg_assets.defs.resources import IlsgResource
from ilsg_assets.instance import fail_orphaned_runs
from pipelines import citysim, lake
from pipelines.drops.ingest import DropChangedError, HashCache, check_unchanged, scan_landing
from pipelines.writer_lock import describe, holder

#: Every asset partitioned by drop: what one drop's run materializes.
DROP_ASSETS = tuple(t.name for t in (lake.RAW_TRAJECTORIES, lake.RAW_SIGNAL_TIMING, lake.DROP_MANIFEST,
                                     lake.MDP_TRANSITIONS))
#: Runs for one drop partition: every asset partitioned by drop.
drop_job = dg.define_asset_job(
    "drop_job",
    selection=dg.AssetSelection.assets(*DROP_ASSETS),
    description="Ingest one drop and build its MDP transitions.",
)

def files_signature(folder) -> str:
    """A short fingerprint of a drop folder's files (size and modification time): it changes when they do."""
    parts = []
    for name in citysim.DROP_FILES:
        try:
            st = (folder / name).stat()
            parts.append(f"{name}:{st.st_size}:{st.st_mtime_ns}")
        except OSError:
            parts.append(f"{name}:-")
    return hashlib.sha256("|".join(parts).encode()).hexdigest()[:12]


def read_cursor(cursor: str | None) -> dict[str, str | None]:
    """The drops requested so far -> their files' signature then (an older cursor is a list of names)."""
    if not cursor:
        return {}
    seen = json.loads(cursor)
    return {name: None for name in seen} if isinstance(seen, list) else dict(seen)


def _changed(context, root, names: list[str]) -> list[str]:
    """Immutability: every ingested drop's files against the lake's hashes, on every tick."""
    notes, cache = [], HashCache.of(root)
    for name in names:
        try:
            check_unchanged(root, name, cache)
        except DropChangedError as e:
            context.log.error(str(e))
            notes.append(str(e))
    cache.save()
    return notes


def _requests(landing, complete: list[str], seen: dict, known: set, done: set):
    """Runs for the drops not ingested yet (again for one set aside whose files changed since)."""
    requests, to_add, cursor = [], [], dict(seen)
    for name in complete:
        signature = files_signature(landing / name)
        if name in done:
            cursor[name] = seen.get(name, signature)
            continue
        if name not in seen:
            run_key = f"drop:{name}"
        elif name not in known and seen[name] != signature:
            run_key = f"drop:{name}:{signature}"  # set aside after a failed ingest, and changed since
        else:
            continue
        requests.append(dg.RunRequest(partition_key=name, run_key=run_key))
        cursor[name] = signature
        if name not in known:
            to_add.append(name)
    return requests, to_add, cursor


@dg.sensor(job=drop_job, minimum_interval_seconds=30, default_status=dg.DefaultSensorStatus.RUNNING,
           description="Watches landing/ and starts one run per new complete drop (drop.json present); refuses "
                       "folders whose name is not a drop id and ingested drops whose files changed, saying why.")
def landing_sensor(context: dg.SensorEvaluationContext, ilsg: IlsgResource) -> dg.SensorResult | dg.SkipReason:
    root = ilsg.root()
    if not root.landing.is_dir():
        return dg.SkipReason(f"{root.landing} does not exist yet")
    for run_id in fail_orphaned_runs(context.instance):
        context.log.warning(f"run {run_id} marked failed: its process is gone")
    busy = holder(root)
    if busy:
        return dg.SkipReason(f"the data root is busy: {describe(busy)} is writing to it; new drops wait for it")
    scan, seen = scan_landing(root.landing), read_cursor(context.cursor)
    notes = [f"refused {name!r}: {why}" for name, why in scan.refused.items()]
    for why in scan.refused.values():
        context.log.error(f"not a drop: {why}")
    if scan.incomplete:
        context.log.info(f"waiting for drop.json in: {', '.join(scan.incomplete)}")
    known = set(context.instance.get_dynamic_partitions(drops_partitions.name))
    done = context.instance.get_materialized_partitions(RAW_TRAJECTORIES) if known else set()
    notes += _changed(context, root, [n for n in scan.complete if n in done])
    requests, to_add, cursor = _requests(root.landing, scan.complete, seen, known, done)
    already = [n for n in scan.complete if n in done and n not in seen]
    if already:
        context.log.info(f"already ingested, not requested again: {', '.join(already)}")
    if not requests:
        reason = "; ".join(["no new complete drop", *notes])
        if cursor != seen:
            return dg.SensorResult(skip_reason=reason, cursor=json.dumps(cursor, sort_keys=True))
        return dg.SkipReason(reason)
    return dg.SensorResult(run_requests=requests, cursor=json.dumps(cursor, sort_keys=True),
                           dynamic_partitions_requests=[drops_partitions.build_add_request(to_add)] if to_add else [])
