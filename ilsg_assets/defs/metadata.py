"""Helpers that turn tables into Dagster metadata (previews, schemas) and name a materialization's
data version."""

import hashlib
import warnings

import dagster as dg
import polars as pl


def preview(df: pl.DataFrame, rows: int = 10) -> dg.MetadataValue:
    head = df.head(rows)
    cols = head.columns
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for row in head.iter_rows():
        lines.append("| " + " | ".join(f"{v:.3f}" if isinstance(v, float) else str(v) for v in row) + " |")
    return dg.MetadataValue.md("\n".join(lines))


def table_schema(df: pl.DataFrame) -> dg.TableSchema:
    return dg.TableSchema(columns=[dg.TableColumn(name, str(dtype)) for name, dtype in df.schema.items()])


def content_version(*names: str) -> dg.DataVersion:
    """A data version from what names an output's content (the source files' sha256s, a model's
    sha256, the dataset id) and, where the content is computed, the code version: the same content
    gets the same version, so re-running it leaves what depends on it in sync in the UI."""
    return dg.DataVersion(hashlib.sha256("\0".join(names).encode()).hexdigest()[:16])


def run_version(context: dg.AssetExecutionContext) -> dg.DataVersion:
    """The data version of an output that nothing cheaper names (a partition's transitions, the
    study it continues, the experiments, the report, the warehouse): the run that made it. Given
    no data version, Dagster would hash the asset's code version with its inputs' versions, which
    misses what else moves the output (the profile, the registry): a re-run would look unchanged."""
    return dg.DataVersion(context.run.run_id)


def versioned_output(value, data_version: dg.DataVersion, metadata: dict) -> dg.Output:
    """`dg.Output` with its data version. The parameter is beta in Dagster 1.13 (pinned < 1.14 in
    pyproject.toml), and its warning would print in every `ilsg run`; `MaterializeResult`'s is not."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", dg.BetaWarning)
        return dg.Output(value, data_version=data_version, metadata=metadata)
