"""The landing sensor: each new complete drop folder becomes a partition and one run."""

import hashlib
import json

import dagster as dg

from ilsg_assets.defs.ingest.assets import RAW_TRAJECTORIES
from ilsg_assets.defs.ingest.partitions import drops_partitions
from ilsg_assets.defs.resources import IlsgResource
from ilsg_assets.instance import fail_orphaned_runs
from pipelines import citysim
from pipelines.ingest import DropChangedError, HashCache, check_unchanged, scan_landing
from pipelines.writer_lock import describe, holder

#: Every asset partitioned by drop: what one drop's run materializes.
DROP_ASSETS = ("raw_trajectories", "raw_signal_timing", "drop_manifest", "mdp_transitions")
#: Runs for one drop partition: every asset partitioned by drop.
drop_job = dg.define_asset_job(
    "drop_job",
    selection=dg.AssetSelection.assets(*DROP_ASSETS),
    description="Ingest one drop and build its MDP transitions.",
)
#: The assets over all drops, after the drops' partitions.
dataset_job = dg.define_asset_job(
    "dataset_job",
    selection=dg.AssetSelection.assets("mdp_dataset"),
    description="Rebuild the assets over all drops (the MDP dataset).",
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


@dg.sensor(job=drop_job, minimum_interval_seconds=30, default_status=dg.DefaultSensorStatus.RUNNING,
           description="Watches landing/ and starts one run per new complete drop (drop.json present); refuses "
                       "folders whose name is not a drop id and ingested drops whose files changed, saying why.")
def landing_sensor(context: dg.SensorEvaluationContext, ilsg: IlsgResource) -> dg.SensorResult | dg.SkipReason:
    root = ilsg.root()
    landing = root.landing
    if not landing.is_dir():
        return dg.SkipReason(f"{landing} does not exist yet")
    for run_id in fail_orphaned_runs(context.instance):
        context.log.warning(f"run {run_id} marked failed: its process is gone")
    busy = holder(root)
    if busy:
        return dg.SkipReason(f"the data root is busy: {describe(busy)} is writing to it; new drops wait for it")
    scan = scan_landing(landing)
    seen = read_cursor(context.cursor)
    notes = []
    for name, why in scan.refused.items():
        context.log.error(f"not a drop: {why}")
        notes.append(f"refused {name!r}: {why}")
    if scan.incomplete:
        context.log.info(f"waiting for drop.json in: {', '.join(scan.incomplete)}")
    known = set(context.instance.get_dynamic_partitions(drops_partitions.name))
    done = context.instance.get_materialized_partitions(RAW_TRAJECTORIES) if known else set()
    # Immutability: every ingested drop's files against the lake's hashes, on every tick.
    cache = HashCache.of(root)
    for name in scan.complete:
        if name in done:
            try:
                check_unchanged(root, name, cache)
            except DropChangedError as e:
                context.log.error(str(e))
                notes.append(str(e))
    cache.save()
    requests, to_add, cursor = [], [], dict(seen)
    for name in scan.complete:
        signature = files_signature(landing / name)
        if name in done:
            cursor[name] = seen.get(name, signature)
            continue
        if name not in seen:
            run_key = f"drop:{name}"
        elif name not in known and seen[name] != signature:
            # Set aside after a failed ingest (its partition removed), and its files changed since: again.
            run_key = f"drop:{name}:{signature}"
        else:
            continue
        requests.append(dg.RunRequest(partition_key=name, run_key=run_key))
        cursor[name] = signature
        if name not in known:
            to_add.append(name)
    already = [n for n in scan.complete if n in done and n not in seen]
    if already:
        context.log.info(f"already ingested, not requested again: {', '.join(already)}")
    if not requests:
        reason = "; ".join(["no new complete drop", *notes])
        if cursor != seen:
            return dg.SensorResult(skip_reason=reason, cursor=json.dumps(cursor, sort_keys=True))
        return dg.SkipReason(reason)
    return dg.SensorResult(
        run_requests=requests,
        dynamic_partitions_requests=[drops_partitions.build_add_request(to_add)] if to_add else [],
        cursor=json.dumps(cursor, sort_keys=True),
    )
