"""MDP transitions per drop, and the dataset over all drops."""

import dagster as dg
import polars as pl

from ilsg_assets.defs.automation import CHAIN
from ilsg_assets.defs.ingest.assets import DROP_MANIFEST, RAW_SIGNAL_TIMING, RAW_TRAJECTORIES
from ilsg_assets.defs.ingest.partitions import drops_partitions
from ilsg_assets.defs.mdp.resources import MdpResource
from ilsg_assets.defs.metadata import content_version, preview, run_version, table_schema, versioned_output
from ilsg_assets.defs.resources import IlsgResource
from pipelines import features as F
from pipelines.atomic import write_atomic
from pipelines.code_versions import module_code_version
from pipelines.drops.dataset import dataset_over_drops
from pipelines.reports.plots import markdown_image, state_distributions
from pipelines.drops.ingest import DropMeta
from pipelines import lake
from pipelines.drops.mdp import build_transitions

#: This group's assets' code version: what the UI compares to mark them unsynced.
CODE_VERSION = module_code_version(__name__)

MDP_TRANSITIONS = dg.AssetKey(lake.MDP_TRANSITIONS.name)
MDP_DATASET = dg.AssetKey("mdp_dataset")
UNITS = {f.name: f.unit for f in F.STATE} | {"a": "m/s^2", "r": ""}


def _reward_table(df: pl.DataFrame) -> dg.MetadataValue:
    lines = ["| part | mean | min | max | share non-zero |", "|---|---|---|---|---|"]
    for col in ("r_e", "r_u", "r_s", "r_slow", "r"):
        s = df[col]
        if s.len() == 0:
            lines.append(f"| {col} | - | - | - | - |")
            continue
        lines.append(f"| {col} | {s.mean():.3f} | {s.min():.3f} | {s.max():.3f} | {(s != 0).mean():.3f} |")
    return dg.MetadataValue.md("\n".join(lines))


def _state_figure(root, drop: str, t) -> dict:
    """The state distributions of the drop's transitions, saved under reports/mdp/<drop>/ and embedded."""
    if not t.height:
        return {}
    png = state_distributions(t, F.STATE_NAMES, UNITS, f"drop {drop}: state, action and reward")
    figure = root.reports / "mdp" / drop / "state_distributions.png"
    write_atomic(figure, lambda tmp: tmp.write_bytes(png))
    return {"state_distributions": dg.MetadataValue.md(markdown_image(png, "state distributions")),
            "figure": dg.MetadataValue.path(str(figure))}


@dg.asset(
    partitions_def=drops_partitions,
    deps=[RAW_TRAJECTORIES, RAW_SIGNAL_TIMING, DROP_MANIFEST],
    group_name="mdp", code_version=CODE_VERSION,
    kinds={"polars", "parquet"},
)
def mdp_transitions(context: dg.AssetExecutionContext, ilsg: IlsgResource, mdp: MdpResource) -> dg.MaterializeResult:
    """The drop's (s, a, r, s') rows at 2 Hz for the study approach; every vehicle kept or dropped with a reason."""
    root, drop, cfg = ilsg.root(), context.partition_key, mdp.config()
    manifest = lake.DROP_MANIFEST.read(root, drop)
    meta, vehicles = DropMeta.from_manifest(manifest), int(manifest["vehicles"][0])
    # From the partition's file, bucket by bucket: the raw table is never held whole.
    build = build_transitions(lake.RAW_TRAJECTORIES.path(root, drop), lake.RAW_SIGNAL_TIMING.read(root, drop), meta, cfg)
    t = build.transitions
    path = lake.MDP_TRANSITIONS.write(root, drop, t)
    lake.MDP_ACCOUNTING.write(root, drop, build.accounting)
    episodes = t["episode_id"].n_unique()
    context.log.info(f"drop {drop}: {vehicles:,} vehicles -> {episodes:,} episodes, "
                     f"{t.height:,} transitions; dropped {build.drop_counts}; "
                     f"signal repaired {build.spat.repaired_s:.1f} s in {build.spat.gaps} gaps")
    if not t.height:
        context.log.warning(f"drop {drop} gives no episode on the study approach {meta.study_approach}")
    return dg.MaterializeResult(data_version=run_version(context), metadata={
        "dagster/row_count": t.height,
        "dagster/column_schema": table_schema(t),
        "episodes": episodes,
        "terminal_episodes": int(t["terminal"].sum()),
        "truncated_episodes": int(t["truncated"].sum()),
        "share_with_leader": round(float(t["leader_id"].is_not_null().mean() or 0.0), 4),
        "vehicles_in": vehicles,
        **{f"dropped {k}": v for k, v in build.drop_counts.items()},
        "signal_repaired_s": round(build.spat.repaired_s, 2),
        "signal_gaps": build.spat.gaps,
        "signal_overlap_s": round(build.spat.overlap_s, 2),
        "reward_parts": _reward_table(t),
        "mdp_config": dg.MetadataValue.json(cfg.as_dict()),
        "mdp_config_hash": cfg.config_hash(),
        **_state_figure(root, drop, t),
        "path": dg.MetadataValue.path(str(path)),
        "preview": preview(t.select("episode_id", "step", *F.STATE_NAMES, "a", "r", "terminal", "truncated")),
    })


def _dataset_metadata(ds, drops: list[str], missing: list[str]) -> dict:
    stats = ["| feature | mean | std | min | max |", "|---|---|---|---|---|"]
    stats += [f"| {k} | {v['mean']:.3f} | {v['std']:.3f} | {v['min']:.3f} | {v['max']:.3f} |" for k, v in ds.stats.items()]
    return {
        "dagster/row_count": ds.transitions.height,
        "dataset_id": ds.dataset_id,
        "drops": ", ".join(drops),
        "drops_left_out": ", ".join(missing),
        "episodes_train": ds.manifest["episodes"].get("train", 0),
        "episodes_validation": ds.manifest["episodes"].get("validation", 0),
        "state_features": ", ".join(ds.manifest["state_features"]),
        "control_zone_start_m": ds.manifest["control_zone"]["start_m"],
        "support": dg.MetadataValue.json(ds.manifest["support"]),
        "normalisation": dg.MetadataValue.md("\n".join(stats)),
        "share_with_leader": round(float(ds.transitions["leader_id"].is_not_null().mean()), 4),
        "reward_parts": _reward_table(ds.transitions),
        "mdp_config_hash": ds.manifest["mdp_config_hash"],
    }


@dg.asset(deps=[MDP_TRANSITIONS], group_name="mdp", code_version=CODE_VERSION, kinds={"polars", "parquet"},
          automation_condition=CHAIN, io_manager_key="dataset_io")
def mdp_dataset(context: dg.AssetExecutionContext, ilsg: IlsgResource, mdp: MdpResource) -> dg.Output:
    """Every drop's transitions, split into train and validation by episode, with normalisation
    statistics, the support the training split covers and the control zone it defines."""
    root = ilsg.root()
    registered = set(context.instance.get_dynamic_partitions(drops_partitions.name))
    drops = [d for d in lake.MDP_TRANSITIONS.partitions(root) if d in registered]
    missing = sorted(registered - set(drops))
    if missing:
        context.log.warning(f"drops without MDP transitions yet, left out: {', '.join(missing)}")
    try:
        ds = dataset_over_drops(root, drops, mdp.config(), ilsg.get_profile().name)
    except ValueError as e:
        raise dg.Failure(str(e)) from e
    context.log.info(f"dataset {ds.dataset_id}: {len(drops)} drops, {ds.transitions.height:,} transitions, "
                     f"episodes {ds.manifest['episodes']}, control zone {ds.manifest['control_zone']['start_m']:.1f} m")
    return versioned_output(ds, data_version=content_version(ds.dataset_id, ds.manifest["content_hash"]),
                            metadata=_dataset_metadata(ds, drops, missing))
