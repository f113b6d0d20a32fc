"""The paper's section 5 as assets, one per experiment (`pipelines/experiments/`): each hands its
experiment what the graph gives it — the dataset (its control zone, drops, validation states), the
champion the gate chose and the policies' versions — runs it in one call, and shows its report
section's figures in the metadata. The Dagster lineage of each names exactly what it evaluated."""

import dagster as dg

from ilsg_assets.defs.automation import CHAIN
from ilsg_assets.defs.ingest.assets import DROP_MANIFEST, RAW_SIGNAL_TIMING, RAW_TRAJECTORIES
from ilsg_assets.defs.mdp.assets import MDP_DATASET
from ilsg_assets.defs.metadata import run_version
from ilsg_assets.defs.resources import IlsgResource
from pipelines import experiments as X
from pipelines.code_versions import module_code_version
from pipelines.drops.dataset import Dataset

#: This group's assets' code version: what the UI compares to mark them unsynced.
CODE_VERSION = module_code_version(__name__)

GROUP = "experiments"
#: Every experiment's inputs: the policies' dataset and the champion.
INPUTS = {"mdp_dataset": dg.AssetIn(MDP_DATASET), "champion": dg.AssetIn("champion")}
#: E1 also runs BC, BCQ and TD3.
BASELINE_POLICIES = {f"{m}_policy": dg.AssetIn(f"{m}_policy") for m in ("bc", "bcq", "td3")}
#: E3/E4 rebuild the dataset's drops from their raw partitions under each variant's MDP.
RAW = [RAW_TRAJECTORIES, RAW_SIGNAL_TIMING, DROP_MANIFEST]


def _section_metadata(section) -> dict:
    """The section with its figures embedded (once), the figure files, table sizes and gaps."""
    meta = {f"{fig}_path": dg.MetadataValue.path(str(path)) for fig, path in section.figures.items()}
    meta["report_section"] = dg.MetadataValue.md(section.markdown_inline())
    for table, df in section.tables.items():
        meta[f"{table}_rows"] = df.height
    if section.gaps:
        meta["gaps"] = dg.MetadataValue.md("\n".join(f"- {g}" for g in section.gaps))
    return meta


def _materialize(context, ilsg: IlsgResource, experiment: X.Experiment, dataset: Dataset, champion: dict,
                 policies: dict[str, dict] | None = None) -> dg.MaterializeResult:
    """Run `experiment` on the graph's inputs, then its report section for the metadata."""
    root = ilsg.root()
    inputs = X.Inputs(root, ilsg.get_profile(), dataset, champion["version"],
                      {p["algorithm"]: p["version"] for p in (policies or {}).values()}, log=context.log.info)
    out = experiment.run(inputs)
    meta = {"path": dg.MetadataValue.path(str(out.path)), "profile": inputs.profile.name,
            "champion": champion["version"], "control_zone_start_m": inputs.zone["start_m"],
            "run": dg.MetadataValue.json({k: v for k, v in out.run.items() if k != "scenario"})}
    if out.result is not None:
        meta |= {"dagster/row_count": out.result.step_rows, "episodes": out.result.decisions.height,
                 "collisions": out.result.collisions.height}
    try:
        meta.update(_section_metadata(experiment.report(out.path, root.reports / experiment.name, None)))
    except Exception as e:  # the runs are kept even when a figure fails; the report asset retries
        context.log.warning(f"{experiment.name}: report section failed: {e!r}")
    return dg.MaterializeResult(data_version=run_version(context), metadata=meta)


def _asset(experiment: X.Experiment, ins: dict, deps=(), kinds=("sumo",)):
    return dg.asset(name=experiment.name, description=experiment.title, group_name=GROUP, code_version=CODE_VERSION,
                    kinds=set(kinds),
                    automation_condition=CHAIN, pool="sumo", ins=ins, deps=list(deps))


@_asset(X.BY_NAME["e1_methods"], {**INPUTS, **BASELINE_POLICIES})
def e1_methods(context: dg.AssetExecutionContext, ilsg: IlsgResource, mdp_dataset: Dataset, champion: dict,
               bc_policy: dict, bcq_policy: dict, td3_policy: dict) -> dg.MaterializeResult:
    return _materialize(context, ilsg, X.BY_NAME["e1_methods"], mdp_dataset, champion,
                        {"bc_policy": bc_policy, "bcq_policy": bcq_policy, "td3_policy": td3_policy})


@_asset(X.BY_NAME["e2_mixed_traffic"], INPUTS)
def e2_mixed_traffic(context: dg.AssetExecutionContext, ilsg: IlsgResource, mdp_dataset: Dataset,
                     champion: dict) -> dg.MaterializeResult:
    return _materialize(context, ilsg, X.BY_NAME["e2_mixed_traffic"], mdp_dataset, champion)


@_asset(X.BY_NAME["e3_ablations"], INPUTS, RAW, ("sumo", "pytorch"))
def e3_ablations(context: dg.AssetExecutionContext, ilsg: IlsgResource, mdp_dataset: Dataset,
                 champion: dict) -> dg.MaterializeResult:
    return _materialize(context, ilsg, X.BY_NAME["e3_ablations"], mdp_dataset, champion)


@_asset(X.BY_NAME["e4_reward_weights"], INPUTS, RAW, ("sumo", "pytorch"))
def e4_reward_weights(context: dg.AssetExecutionContext, ilsg: IlsgResource, mdp_dataset: Dataset,
                      champion: dict) -> dg.MaterializeResult:
    return _materialize(context, ilsg, X.BY_NAME["e4_reward_weights"], mdp_dataset, champion)


@_asset(X.BY_NAME["e5_robustness"], INPUTS)
def e5_robustness(context: dg.AssetExecutionContext, ilsg: IlsgResource, mdp_dataset: Dataset,
                  champion: dict) -> dg.MaterializeResult:
    return _materialize(context, ilsg, X.BY_NAME["e5_robustness"], mdp_dataset, champion)


@_asset(X.BY_NAME["e6_decision_time"], INPUTS, kinds=("pytorch",))
def e6_decision_time(context: dg.AssetExecutionContext, ilsg: IlsgResource, mdp_dataset: Dataset,
                     champion: dict) -> dg.MaterializeResult:
    return _materialize(context, ilsg, X.BY_NAME["e6_decision_time"], mdp_dataset, champion)
