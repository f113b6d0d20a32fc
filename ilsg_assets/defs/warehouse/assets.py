"""The DuckDB warehouse: every table of the lake, the registry, the Optuna studies and the
experiments in one file, with a lineage view from each result back to the drops' hashes."""

import dagster as dg
from dagster_duckdb import DuckDBResource

from ilsg_assets.defs.automation import CHAIN
from ilsg_assets.defs.metadata import preview, run_version
from ilsg_assets.defs.resources import IlsgResource
from pipelines.code_versions import module_code_version
from pipelines.experiments import EXPERIMENTS
from pipelines.methods import LEARNED
from warehouse.load import load_warehouse
from warehouse.query import E1_COLUMNS, canned, run_query

#: This group's assets' code version: what the UI compares to mark them unsynced.
CODE_VERSION = module_code_version(__name__)

#: What the warehouse reads. Listed as keys, not imported definitions: the warehouse depends on
#: their outputs in the data root, and an upstream asset not defined (yet) is still a valid dependency.
UPSTREAM = ("mdp_dataset", "crr_tuning", *(f"{m}_policy" for m in LEARNED), "champion", *(e.name for e in EXPERIMENTS))


@dg.asset(deps=[dg.AssetKey(k) for k in UPSTREAM], group_name="warehouse", code_version=CODE_VERSION, kinds={"duckdb"},
          automation_condition=CHAIN)
def warehouse(context: dg.AssetExecutionContext, ilsg: IlsgResource) -> dg.MaterializeResult:
    """Rebuild the warehouse from the data root in one transaction; `ilsg sql` queries it."""
    root = ilsg.root()
    root.warehouse.parent.mkdir(parents=True, exist_ok=True)
    # dagster-duckdb's resource for its connection, which retries while a reader (`ilsg sql`) holds
    # the file; built here rather than declared in Definitions because the file's path follows the
    # data root that IlsgResource resolves at run time.
    db = DuckDBResource(database=str(root.warehouse))
    notes: list[str] = []
    counts = load_warehouse(root, ilsg.get_profile().name, connect=db.get_connection, notes=notes)
    for note in notes:
        context.log.warning(note)
    comparison = run_query(canned("method_comparison"), root)
    table = ["| table or view | rows |", "|---|---|"] + [f"| {t} | {n:,} |" for t, n in counts.items()]
    context.log.info(f"warehouse {root.warehouse}: " + ", ".join(f"{t} {n}" for t, n in counts.items() if n))
    return dg.MaterializeResult(data_version=run_version(context), metadata={
        "path": dg.MetadataValue.path(str(root.warehouse)),
        "tables": dg.MetadataValue.md("\n".join(table)),
        "row_counts": dg.MetadataValue.json(counts),
        "evaluation_summaries": counts["evaluation_summaries"],
        "model_versions": counts["model_versions"],
        "lineage_rows": counts["lineage"],
        "method_comparison": preview(comparison.select([c for c in E1_COLUMNS if c in comparison.columns])),
        "left_out": "\n".join(notes),
    })
