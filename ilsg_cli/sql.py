"""`ilsg sql`: query the DuckDB warehouse, read-only — free SQL or a canned query by name.

Read-only by construction (`warehouse.query.READ_ONLY_CONFIG`): whatever the SQL says, the
connection cannot write or read other files, attach databases, install or load extensions, or
change its own settings; such a statement fails with DuckDB's message and exit 1.
"""

from __future__ import annotations

import json
import sys

import click

from pipelines.paths import DataRoot


@click.command("sql")
@click.argument("sql_text", metavar="QUERY", required=False)
@click.option("--query", "name", default=None, help="Run the canned query NAME (see --list).")
@click.option("--format", "fmt", type=click.Choice(["table", "csv", "json"]), default="table", show_default=True,
              help="table: aligned text; csv: a header and rows; json: a list of row objects.")
@click.option("--list", "list_queries", is_flag=True, help="List the canned queries and what each answers.")
def sql(sql_text: str | None, name: str | None, fmt: str, list_queries: bool) -> None:
    """Query the warehouse ($ILSG_HOME/warehouse.duckdb) with QUERY, or a canned query with --query NAME.

    Read-only: no statement can write a file, read one other than the warehouse, ATTACH, INSTALL,
    LOAD or SET.

    \b
    Examples:
      ilsg sql --list
      ilsg sql --query method_comparison
      ilsg sql --query lineage --format json
      ilsg sql "SELECT version, algorithm, dataset_id FROM model_versions" --format csv
    """
    from warehouse.query import WarehouseError, canned, canned_queries, execute

    if list_queries:
        for query_name, about in canned_queries().items():
            click.echo(f"{query_name:>18}  {about}")
        return
    if (sql_text is None) == (name is None):
        raise click.UsageError("give either QUERY (SQL text) or --query NAME (see --list)")
    try:
        result = execute(canned(name) if name else sql_text, DataRoot.resolve())
    except WarehouseError as e:
        click.echo(f"ilsg sql: {e}", err=True)
        sys.exit(1)
    if fmt == "json":
        click.echo(json.dumps(result.records(), indent=2))
    elif fmt == "csv":
        click.echo(result.csv(), nl=False)
    else:
        click.echo(result.table())
        click.echo(f"{result.frame.height} rows", err=True)
