"""The report: the training curves and every experiment's section (the explicit list
`pipelines.experiments.EXPERIMENTS`) in one Markdown file with its PNG figures under `reports/`,
the sections also in the asset's metadata."""

import dagster as dg

from ilsg_assets.defs.automation import CHAIN
from ilsg_assets.defs.metadata import run_version
from ilsg_assets.defs.resources import IlsgResource
from pipelines import experiments as X
from pipelines.code_versions import module_code_version
from pipelines.methods import LEARNED

#: This group's assets' code version: what the UI compares to mark them unsynced.
CODE_VERSION = module_code_version(__name__)

POLICIES = {f"{m}_policy": dg.AssetIn(f"{m}_policy") for m in LEARNED}


@dg.asset(group_name="reports", code_version=CODE_VERSION, kinds={"markdown"}, automation_condition=CHAIN,
          ins={**POLICIES, "champion": dg.AssetIn("champion"),
               **{e.name: dg.AssetIn(e.name, dagster_type=dg.Nothing) for e in X.EXPERIMENTS}})
def report(context: dg.AssetExecutionContext, ilsg: IlsgResource, crr_policy: dict, bc_policy: dict,
           bcq_policy: dict, td3_policy: dict, champion: dict) -> dg.MaterializeResult:
    """reports/report.md: Table 4 with confidence intervals and the paper's values, Table 5, Figs. 5–11."""
    from models.registry import Registry
    from pipelines import reports
    from pipelines.paths import code_version

    root, prof = ilsg.root(), ilsg.get_profile()
    cards = [Registry(root).card(p["version"]) for p in (crr_policy, bc_policy, bcq_policy, td3_policy)]
    sections = [reports.report_training(cards, root.reports / "training")]
    for e in X.EXPERIMENTS:
        try:
            sections.append(e.report(X.experiment_dir(root, e.name), root.reports / e.name, None))
        except FileNotFoundError as err:
            context.log.warning(f"{e.name} left out of the report: {err}")
    header = {"profile": prof.name, "code_version": code_version(), "data_root": str(root.home),
              "champion": champion["version"], "policies": {c["algorithm"]: c["version"] for c in cards}}
    path = reports.write_report(sections, root.reports, header)
    figures = sum(len(s.figures) for s in sections)
    context.log.info(f"report {path}: {len(sections)} sections, {figures} figures")
    meta = {"path": dg.MetadataValue.path(str(path)), "sections": len(sections), "figures": figures}
    return dg.MaterializeResult(data_version=run_version(context),
                                metadata=meta | {s.title: dg.MetadataValue.md(s.markdown_inline()) for s in sections})
