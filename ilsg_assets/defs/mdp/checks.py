"""Checks on a drop's transitions: the contract, the accounting of every vehicle, no NaN."""

import dagster as dg
import pandera.polars as pa
import polars as pl

from ilsg_assets.defs.ingest.partitions import drops_partitions
from ilsg_assets.defs.mdp.assets import MDP_TRANSITIONS
from ilsg_assets.defs.resources import IlsgResource
from pipelines import lake
from pipelines.schemas import MdpTransitions


@dg.asset_check(asset=MDP_TRANSITIONS, blocking=True, partitions_def=drops_partitions,
                description="The partition satisfies the MdpTransitions pandera model.")
def mdp_transitions_schema(context: dg.AssetCheckExecutionContext, ilsg: IlsgResource) -> dg.AssetCheckResult:
    df = lake.MDP_TRANSITIONS.read(ilsg.root(), context.partition_key)
    try:
        MdpTransitions.validate(df, lazy=True)
    except pa.errors.SchemaErrors as e:
        return dg.AssetCheckResult(passed=False, metadata={"failures": e.failure_cases.height,
                                                           "failure_cases": dg.MetadataValue.md(str(e.failure_cases.head(20)))})
    return dg.AssetCheckResult(passed=True, metadata={"rows": df.height})


@dg.asset_check(asset=MDP_TRANSITIONS, blocking=True, partitions_def=drops_partitions,
                description="Every vehicle of the raw drop is kept as an episode or dropped with a reason.")
def mdp_accounting(context: dg.AssetCheckExecutionContext, ilsg: IlsgResource) -> dg.AssetCheckResult:
    root, drop = ilsg.root(), context.partition_key
    vehicles = set(lake.RAW_TRAJECTORIES.read(root, drop)["car_id"].unique())
    acc = lake.MDP_ACCOUNTING.read(root, drop)
    episodes = set(lake.MDP_TRANSITIONS.read(root, drop)["car_id"].unique())
    kept = set(acc.filter(pl.col("kept"))["car_id"])
    unaccounted = vehicles - set(acc["car_id"])
    passed = not unaccounted and kept == episodes and acc["reason"].is_null().sum() == len(kept)
    reasons = dict(acc.filter(~pl.col("kept")).group_by("reason").len().iter_rows())
    return dg.AssetCheckResult(passed=passed, metadata={
        "vehicles": len(vehicles), "kept": len(kept), "unaccounted": len(unaccounted),
        **{f"dropped {k}": int(v) for k, v in reasons.items()},
    })


@dg.asset_check(asset=MDP_TRANSITIONS, blocking=True, partitions_def=drops_partitions,
                description="No NaN in any float column (TTC is null, never NaN, where there is no conflict).")
def mdp_no_nan(context: dg.AssetCheckExecutionContext, ilsg: IlsgResource) -> dg.AssetCheckResult:
    df = lake.MDP_TRANSITIONS.read(ilsg.root(), context.partition_key)
    floats = [c for c, t in df.schema.items() if t.is_float()]
    nan = {c: int(n) for c, n in zip(floats, df.select(pl.col(floats).is_nan().sum()).row(0)) if n}
    return dg.AssetCheckResult(passed=not nan, metadata={"columns_with_nan": dg.MetadataValue.json(nan)})
