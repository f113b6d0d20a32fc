"""The raw tables of a drop: typed, validated, SI units, in the lake."""

import dagster as dg

from ilsg_assets.defs.ingest.partitions import drops_partitions
from ilsg_assets.defs.metadata import preview, table_schema
from ilsg_assets.defs.resources import IlsgResource
from pipelines.ingest import DropError, read_drop
from pipelines.lake import write_partition

RAW_TRAJECTORIES = dg.AssetKey("raw_trajectories")
RAW_SIGNAL_TIMING = dg.AssetKey("raw_signal_timing")
DROP_MANIFEST = dg.AssetKey("drop_manifest")


@dg.multi_asset(
    specs=[
        dg.AssetSpec(RAW_TRAJECTORIES, description="Validated drone trajectories of one drop: metres, m/s, one row per frame and vehicle.",
                     kinds={"polars", "parquet"}, group_name="ingest"),
        dg.AssetSpec(RAW_SIGNAL_TIMING, description="Validated signal state intervals of one drop, states G/Y/R.",
                     kinds={"polars", "parquet"}, group_name="ingest"),
        dg.AssetSpec(DROP_MANIFEST, description="One row per drop: site, fps, study approach, source files' sha256.",
                     kinds={"parquet"}, group_name="ingest"),
    ],
    partitions_def=drops_partitions,
    can_subset=False,
)
def raw_drop(context: dg.AssetExecutionContext, ilsg: IlsgResource):
    """Read `landing/<drop>/`, refuse it with a precise error if it is bad, write its lake partitions."""
    root = ilsg.root()
    drop_id = context.partition_key
    drop_dir = root.landing / drop_id
    try:
        drop = read_drop(drop_dir)
    except DropError as e:
        raise dg.Failure(
            description=str(e),
            metadata={"file": str(e.file), "column": e.column or "", "line": e.line or 0, "value": repr(e.value)},
        ) from e
    traj, signal, meta = drop.trajectories, drop.signal_timing, drop.meta
    context.log.info(f"drop {drop_id}: {traj.height:,} trajectory rows, {traj['car_id'].n_unique():,} vehicles, "
                     f"{signal.height} signal intervals")
    traj_path = write_partition(root, "raw_trajectories", drop_id, traj)
    signal_path = write_partition(root, "raw_signal_timing", drop_id, signal)
    duration_s = float(traj["t_s"].max() - traj["t_s"].min())
    manifest = meta.manifest_row(drop.sha256, duration_s, traj.height, traj["car_id"].n_unique())
    manifest_path = write_partition(root, "drop_manifest", drop_id, manifest)
    hashes = {f"sha256 {name}": digest for name, digest in drop.sha256.items()}
    yield dg.MaterializeResult(asset_key=RAW_TRAJECTORIES, metadata={
        "dagster/row_count": traj.height,
        "dagster/column_schema": table_schema(traj),
        "vehicles": traj["car_id"].n_unique(),
        "duration_s": round(duration_s, 2),
        "path": dg.MetadataValue.path(str(traj_path)),
        "preview": preview(traj),
        **hashes,
    })
    yield dg.MaterializeResult(asset_key=RAW_SIGNAL_TIMING, metadata={
        "dagster/row_count": signal.height,
        "signal_groups": ", ".join(sorted(signal["signal_group"].unique())),
        "path": dg.MetadataValue.path(str(signal_path)),
        "preview": preview(signal),
        **hashes,
    })
    yield dg.MaterializeResult(asset_key=DROP_MANIFEST, metadata={
        "site": meta.site, "fps": meta.fps,
        "study_approach": dg.MetadataValue.json(meta.study_approach),
        "study_approach_is_default": meta.study_approach_is_default,
        "path": dg.MetadataValue.path(str(manifest_path)),
        **hashes,
    })
