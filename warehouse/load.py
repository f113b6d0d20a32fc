"""Loading the warehouse: the schema in `warehouse/schema/*.sql` applied in order, then every
source's rows, all in one transaction.

The warehouse is derived: each load re-reads every source (`warehouse.sources`) and replaces
every table whole, so a re-run gives the same rows, never more, and a crash mid-load leaves
the previous warehouse as it was. A missing source gives an empty table, not an error.
DuckDB has one writer: only the `warehouse` asset calls this; everything else reads.
"""

from __future__ import annotations

import contextlib
import re
from collections.abc import Callable
from contextlib import AbstractContextManager
from datetime import datetime, timezone
from pathlib import Path

import duckdb
import polars as pl

from pipelines.paths import DataRoot
from warehouse import sources

SCHEMA_DIR = Path(__file__).resolve().parent / "schema"
_CREATED = re.compile(r"CREATE\s+OR\s+REPLACE\s+(TABLE|VIEW)\s+(\w+)", re.IGNORECASE)

Connect = Callable[[], AbstractContextManager[duckdb.DuckDBPyConnection]]


def schema_files() -> list[Path]:
    """The schema's SQL files in the order they are applied (by file name)."""
    return sorted(SCHEMA_DIR.glob("*.sql"))


def schema_objects() -> dict[str, list[str]]:
    """{"TABLE": [...], "VIEW": [...]}: what the schema files create, in order."""
    out: dict[str, list[str]] = {"TABLE": [], "VIEW": []}
    for f in schema_files():
        for kind, name in _CREATED.findall(f.read_text()):
            out[kind.upper()].append(name)
    return out


@contextlib.contextmanager
def _connect_file(path: Path):
    path.parent.mkdir(parents=True, exist_ok=True)
    con = duckdb.connect(str(path))
    try:
        yield con
    finally:
        con.close()


def _insert(con: duckdb.DuckDBPyConnection, table: str, rows: sources.Rows, notes: list[str] | None) -> None:
    df = rows if isinstance(rows, pl.DataFrame) else pl.DataFrame(rows, infer_schema_length=None)
    if df.height == 0:
        return
    columns = {r[0] for r in con.execute(
        "SELECT column_name FROM duckdb_columns() WHERE schema_name = 'main' AND table_name = ?", [table]).fetchall()}
    extra = [c for c in df.columns if c not in columns]
    if extra and notes is not None:
        notes.append(f"{table}: source columns not in the schema, not loaded: {', '.join(extra)}")
    df = df.select([c for c in df.columns if c in columns])
    # NaN (0/0: a CV whose mean is 0) is "undefined" in SQL terms: NULL, which aggregates skip.
    df = df.with_columns(pl.col(c).fill_nan(None) for c, t in df.schema.items() if t.is_float())
    con.register("_ilsg_source", df)
    try:
        # BY NAME: a column the source lacks (an older parquet) stays NULL.
        con.execute(f'INSERT INTO "{table}" BY NAME SELECT * FROM _ilsg_source')
    except duckdb.Error as e:
        raise RuntimeError(f"warehouse table {table}: cannot load its {df.height} source rows: {e}") from e
    finally:
        con.unregister("_ilsg_source")


def load_warehouse(root: DataRoot, profile: str, *, connect: Connect | None = None,
                   notes: list[str] | None = None) -> dict[str, int]:
    """Rebuild the warehouse from the data root's sources; returns the rows of every table and view.

    `connect` opens the write connection (default: `root.warehouse`, created if missing; the
    Dagster asset passes dagster-duckdb's, which retries while a reader holds the file).
    `notes`, when given, collects what was left out (incomplete experiments, unknown columns).
    """
    from pipelines.paths import code_version

    # Every source is read before the database is opened: an unreadable source changes nothing.
    rows = sources.read_all(root, notes)
    objects = schema_objects()
    unknown = sorted(set(rows) - set(objects["TABLE"]))
    if unknown:
        raise RuntimeError(f"sources give tables the schema does not define: {unknown}")
    with (connect or (lambda: _connect_file(root.warehouse)))() as con:
        con.execute("BEGIN TRANSACTION")
        try:
            for f in schema_files():
                con.execute(f.read_text())
            for table, data in rows.items():
                _insert(con, table, data, notes)
            con.execute("INSERT INTO warehouse_load VALUES (?, ?, ?, ?)",
                        [datetime.now(timezone.utc).replace(tzinfo=None), profile, code_version(), str(root.home)])
            counts = {name: con.execute(f'SELECT count(*) FROM "{name}"').fetchone()[0]
                      for name in objects["TABLE"] + objects["VIEW"]}
            con.execute("COMMIT")
        except BaseException:
            con.execute("ROLLBACK")
            raise
    return counts
