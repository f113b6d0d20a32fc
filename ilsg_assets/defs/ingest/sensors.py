"""The landing sensor: each new complete drop folder becomes a partition and one run."""

import json
import re

import dagster as dg

from ilsg_assets.defs.ingest.assets import RAW_TRAJECTORIES
from ilsg_assets.defs.ingest.partitions import drops_partitions
from ilsg_assets.defs.resources import IlsgResource
from pipelines.ingest import is_complete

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

DROP_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.\-]{0,127}$")


@dg.sensor(job=drop_job, minimum_interval_seconds=30, default_status=dg.DefaultSensorStatus.RUNNING,
           description="Watches landing/ and starts one run per new complete drop (drop.json present).")
def landing_sensor(context: dg.SensorEvaluationContext, ilsg: IlsgResource) -> dg.SensorResult | dg.SkipReason:
    landing = ilsg.root().landing
    if not landing.is_dir():
        return dg.SkipReason(f"{landing} does not exist yet")
    seen = set(json.loads(context.cursor)) if context.cursor else set()
    new, incomplete = [], []
    for folder in sorted(p for p in landing.iterdir() if p.is_dir() and not p.name.startswith(".")):
        if folder.name in seen:
            continue
        if not DROP_ID.match(folder.name):
            context.log.warning(f"ignoring {folder}: a drop folder name must match {DROP_ID.pattern}")
            continue
        (new if is_complete(folder) else incomplete).append(folder.name)
    if incomplete:
        context.log.info(f"waiting for drop.json in: {', '.join(incomplete)}")
    if not new:
        return dg.SkipReason("no new complete drop")
    known = set(context.instance.get_dynamic_partitions(drops_partitions.name))
    to_add = [k for k in new if k not in known]
    # A drop already ingested by another route (the main job, the UI) needs no run of its own.
    done = context.instance.get_materialized_partitions(RAW_TRAJECTORIES) if known else set()
    to_run = [k for k in new if k not in done]
    if len(to_run) < len(new):
        context.log.info(f"already ingested, not requested again: {', '.join(k for k in new if k in done)}")
    return dg.SensorResult(
        run_requests=[dg.RunRequest(partition_key=k, run_key=f"drop:{k}") for k in to_run],
        dynamic_partitions_requests=[drops_partitions.build_add_request(to_add)] if to_add else [],
        cursor=json.dumps(sorted(seen | set(new))),
    )
