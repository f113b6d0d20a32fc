"""Schema checks on the lake partitions: the pandera contract, re-read from what was written."""

import dagster as dg
import pandera.polars as pa

from ilsg_assets.defs.ingest.assets import RAW_SIGNAL_TIMING, RAW_TRAJECTORIES
from ilsg_assets.defs.ingest.partitions import drops_partitions
from ilsg_assets.defs.resources import IlsgResource
from pipelines import lake
from pipelines.schemas import RawTrajectories, SignalTiming


def _validate(model: type[pa.DataFrameModel], table: lake.LakeTable, context: dg.AssetCheckExecutionContext,
              ilsg: IlsgResource) -> dg.AssetCheckResult:
    df = table.read(ilsg.root(), context.partition_key)
    try:
        model.validate(df, lazy=True)
    except pa.errors.SchemaErrors as e:
        cases = e.failure_cases
        return dg.AssetCheckResult(passed=False, metadata={
            "failures": cases.height,
            "failure_cases": dg.MetadataValue.md(str(cases.head(20))),
        })
    return dg.AssetCheckResult(passed=True, metadata={"rows": df.height, "model": model.__name__})


@dg.asset_check(asset=RAW_TRAJECTORIES, blocking=True, partitions_def=drops_partitions,
                description="The partition satisfies the RawTrajectories pandera model.")
def raw_trajectories_schema(context: dg.AssetCheckExecutionContext, ilsg: IlsgResource) -> dg.AssetCheckResult:
    return _validate(RawTrajectories, lake.RAW_TRAJECTORIES, context, ilsg)


@dg.asset_check(asset=RAW_SIGNAL_TIMING, blocking=True, partitions_def=drops_partitions,
                description="The partition satisfies the SignalTiming pandera model.")
def raw_signal_timing_schema(context: dg.AssetCheckExecutionContext, ilsg: IlsgResource) -> dg.AssetCheckResult:
    return _validate(SignalTiming, lake.RAW_SIGNAL_TIMING, context, ilsg)
