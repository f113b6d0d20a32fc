"""The report: every experiment's section and the training curves in one Markdown file with
its PNG figures under `reports/`, the figures also in the asset's metadata."""

import dagster as dg

from ilsg_assets.defs.automation import CHAIN
from ilsg_assets.defs.resources import IlsgResource
from pipelines import experiments as X

POLICIES = X.POLICY_ASSETS


@dg.asset(group_name="reports", kinds={"markdown"}, automation_condition=CHAIN,
          ins={**{k: dg.AssetIn(k) for k in POLICIES}, **{e: dg.AssetIn(e, dagster_type=dg.Nothing) for e in X.EXPERIMENTS}})
def report(context: dg.AssetExecutionContext, ilsg: IlsgResource, crr_policy: dict, bc_policy: dict,
           bcq_policy: dict, td3_policy: dict) -> dg.MaterializeResult:
    """reports/report.md: Table 4 with confidence intervals and the paper's values, Table 5, Figs. 5–11."""
    from models.registry import Registry
    from pipelines.paths import code_version
    from pipelines import reports

    root, prof = ilsg.root(), ilsg.get_profile()
    reg = Registry(root)
    cards = [reg.card(p["version"]) for p in (crr_policy, bc_policy, bcq_policy, td3_policy)]
    sections = [reports.report_training(cards, root.reports / "training")]
    for name in X.EXPERIMENTS:
        try:
            sections.append(getattr(reports, f"report_{name.split('_')[0]}")(X.experiment_dir(root, name),
                                                                            root.reports / name))
        except FileNotFoundError as e:
            context.log.warning(f"{name} left out of the report: {e}")
    header = {"profile": prof.name, "code_version": code_version(), "data_root": str(root.home),
              "champion": reg.aliases().get("champion"), "policies": {c["algorithm"]: c["version"] for c in cards}}
    path = reports.write_report(sections, root.reports, header)
    figures = {f"{s.title}: {k}": p for s in sections for k, p in s.figures.items()}
    context.log.info(f"report {path}: {len(sections)} sections, {len(figures)} figures")
    meta = {"path": dg.MetadataValue.path(str(path)), "sections": len(sections), "figures": len(figures)}
    for s in sections:
        meta[s.title] = dg.MetadataValue.md(s.markdown_inline())
    return dg.MaterializeResult(metadata=meta)
