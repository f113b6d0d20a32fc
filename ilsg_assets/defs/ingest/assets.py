"""The raw tables of a drop: typed, validated, SI units, in the lake."""

import dagster as dg

from ilsg_assets.defs.ingest.partitions import drops_partitions
from ilsg_assets.defs.metadata import content_version, preview, table_schema
from ilsg_assets.defs.resources import IlsgResource
from pipelines.code_versions import module_code_version
from pipelines.drops.ingest import DropChangedError, DropError, ingest_drop, lake_hashes

from pipelines import lake

#: This group's assets' code version: what the UI compares to mark them unsynced.
CODE_VERSION = module_code_version(__name__)

#: The drop's assets are its lake tables, by the tables' own handles.
RAW_TRAJECTORIES = dg.AssetKey(lake.RAW_TRAJECTORIES.name)
RAW_SIGNAL_TIMING = dg.AssetKey(lake.RAW_SIGNAL_TIMING.name)
DROP_MANIFEST = dg.AssetKey(lake.DROP_MANIFEST.name)


class IngestConfig(dg.Config):
    """How a drop is ingested."""

    #: Re-ingest a drop whose files changed since it was ingested: its new files and hashes take the
    #: old ones' place in the lake (what `ilsg replace-drop` does). Without it a changed drop is refused.
    replace: bool = False


def _failure(e: DropError) -> dg.Failure:
    metadata = {"file": str(e.file), "column": e.column or "", "line": e.line or 0, "value": repr(e.value)}
    if isinstance(e, DropChangedError):
        metadata |= {f"sha256 {c.path.name} (lake)": c.lake_sha256 for c in e.changes}
        metadata |= {f"sha256 {c.path.name} (now)": c.now_sha256 or "(gone)" for c in e.changes}
    return dg.Failure(description=str(e), metadata=metadata)


@dg.multi_asset(
    specs=[
        dg.AssetSpec(RAW_TRAJECTORIES, description="Validated drone trajectories of one drop: metres, m/s, one row per frame and vehicle.",
                     kinds={"polars", "parquet"}, group_name="ingest", code_version=CODE_VERSION),
        dg.AssetSpec(RAW_SIGNAL_TIMING, description="Validated signal state intervals of one drop, states G/Y/R.",
                     kinds={"polars", "parquet"}, group_name="ingest", code_version=CODE_VERSION),
        dg.AssetSpec(DROP_MANIFEST, description="One row per drop: site, fps, study approach, source files' sha256.",
                     kinds={"parquet"}, group_name="ingest", code_version=CODE_VERSION),
    ],
    partitions_def=drops_partitions,
    can_subset=False,
)
def raw_drop(context: dg.AssetExecutionContext, ilsg: IlsgResource, config: IngestConfig):
    """Read `landing/<drop>/`, refuse it with a precise error if it is bad, write its lake partitions.

    A bad drop never ingested before is set aside: its partition is removed again (the failed run
    keeps the message), so that it holds up neither the other drops nor the chain over all drops;
    fixing its files brings it back (the sensor, or the next `ilsg run`). A drop already in the lake
    whose files changed is refused and keeps its partition and its data.
    """
    root = ilsg.root()
    drop_id = context.partition_key
    try:
        ingested = ingest_drop(root, drop_id, replace=config.replace)
    except DropError as e:
        if not isinstance(e, DropChangedError) and lake_hashes(root, drop_id) is None:
            context.instance.delete_dynamic_partition(drops_partitions.name, drop_id)
            context.log.warning(f"drop {drop_id} set aside (its partition removed) until its files are fixed")
        raise _failure(e) from e
    drop = ingested.drop
    context.log.info(f"drop {drop_id}: {drop.trajectories.height:,} trajectory rows, "
                     f"{drop.trajectories['car_id'].n_unique():,} vehicles, {drop.signal_timing.height} signal intervals")
    if ingested.previous and ingested.previous != {k.replace('.', '_'): v for k, v in drop.sha256.items()}:
        context.log.warning(f"drop {drop_id} replaced: sha256 before {ingested.previous}, now {drop.sha256}")
    yield from _results(ingested, config)


def _results(ingested, config: IngestConfig):
    """The three tables' materializations with their metadata: sizes, schema, preview, paths, hashes."""
    drop, paths = ingested.drop, ingested.paths
    traj, signal, meta = drop.trajectories, drop.signal_timing, drop.meta
    hashes = {f"sha256 {name}": digest for name, digest in drop.sha256.items()}
    # The drop's files and the code that reads them name all three tables' content.
    version = content_version(CODE_VERSION, *(f"{name}={digest}" for name, digest in sorted(drop.sha256.items())))
    yield dg.MaterializeResult(asset_key=RAW_TRAJECTORIES, data_version=version, metadata={
        "dagster/row_count": traj.height,
        "dagster/column_schema": table_schema(traj),
        "vehicles": traj["car_id"].n_unique(),
        "duration_s": round(ingested.duration_s, 2),
        "path": dg.MetadataValue.path(str(paths[lake.RAW_TRAJECTORIES.name])),
        "preview": preview(traj),
        **hashes,
    })
    yield dg.MaterializeResult(asset_key=RAW_SIGNAL_TIMING, data_version=version, metadata={
        "dagster/row_count": signal.height,
        "signal_groups": ", ".join(sorted(signal["signal_group"].unique())),
        "path": dg.MetadataValue.path(str(paths[lake.RAW_SIGNAL_TIMING.name])),
        "preview": preview(signal),
        **hashes,
    })
    yield dg.MaterializeResult(asset_key=DROP_MANIFEST, data_version=version, metadata={
        "site": meta.site, "fps": meta.fps,
        "study_approach": dg.MetadataValue.json(meta.study_approach),
        "study_approach_is_default": meta.study_approach_is_default,
        "path": dg.MetadataValue.path(str(paths[lake.DROP_MANIFEST.name])),
        "replaced": bool(ingested.previous) and config.replace,
        **hashes,
    })
