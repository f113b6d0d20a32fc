"""Querying the warehouse: canned queries in `warehouse/queries/*.sql` and free SQL, always over a
read-only connection (a query can never write, and never holds the file for long).

Read-only by construction, not by a list of forbidden words: the database is opened read-only,
with DuckDB's external access off (no file is read or written but the warehouse itself: no `COPY
... TO`, `EXPORT DATABASE`, `ATTACH`, `read_csv`, `INSTALL` or `LOAD`), extensions neither
installed nor loaded on their own, no spilling to a temporary folder, and the configuration locked
so that no statement can change any of that (`SET`, `RESET`, `PRAGMA`).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from datetime import date, datetime, time, timedelta
from decimal import Decimal
from pathlib import Path

import duckdb
import polars as pl

from pipelines.paths import DataRoot

QUERIES_DIR = Path(__file__).resolve().parent / "queries"


#: The columns of `method_comparison` worth a glance (the main job prints them, the asset previews them).
E1_COLUMNS = ("method", "seeds", "reached_line_share", "travel_time_mean", "stops_mean", "ood_share", "shield_share",
              "ttc_mean", "ttc_mean_lo", "ttc_mean_hi", "jerk_mean", "time_headway_mean", "near_miss_2s", "near_miss_05s", "collisions",
              "emergency_braking_share")


class WarehouseError(RuntimeError):
    pass


def canned_queries() -> dict[str, str]:
    """Name → what it answers (the file's header comment, without its leading `name:`)."""
    out = {}
    for path in sorted(QUERIES_DIR.glob("*.sql")):
        header = []
        for line in path.read_text().splitlines():
            if not line.startswith("--"):
                break
            header.append(line.removeprefix("--").strip())
        out[path.stem] = " ".join(header).removeprefix(f"{path.stem}:").strip()
    return out


def canned(name: str) -> Path:
    path = QUERIES_DIR / f"{name}.sql"
    if not path.exists():
        raise WarehouseError(f"no canned query {name!r}; known: {', '.join(canned_queries())}")
    return path


#: The settings of every query connection (see the module's docstring); `lock_configuration` last in
#: meaning: after it, no statement changes a setting.
READ_ONLY_CONFIG = {
    "enable_external_access": False,
    "autoinstall_known_extensions": False,
    "autoload_known_extensions": False,
    "allow_community_extensions": False,
    "allow_unsigned_extensions": False,
    "allow_persistent_secrets": False,
    "temp_directory": "",
    "lock_configuration": True,
}
_REFUSED = ("Permission Error", "configuration has been locked", "read-only mode", "disabled through configuration",
            "disabled by configuration")


def connect_read_only(db: Path | DataRoot) -> duckdb.DuckDBPyConnection:
    path = db.warehouse if isinstance(db, DataRoot) else Path(db)
    if not path.exists():
        raise WarehouseError(f"no warehouse at {path} yet: materialize the `warehouse` asset first "
                             "(Dagster UI, or `ilsg run`)")
    try:
        return duckdb.connect(str(path), read_only=True, config=dict(READ_ONLY_CONFIG))
    except duckdb.IOException as e:
        # DuckDB: while the warehouse asset writes, no other process can open the file.
        raise WarehouseError(f"cannot open {path} (is the warehouse being loaded right now? try again): {e}") from e
    except duckdb.Error as e:
        raise WarehouseError(f"cannot open {path} read-only: {e}") from e


@dataclass(frozen=True)
class Result:
    frame: pl.DataFrame
    #: Columns DuckDB typed JSON (they arrive as text); `records` parses them.
    json_columns: tuple[str, ...] = ()

    def records(self) -> list[dict]:
        """The rows as JSON-ready objects: JSON columns parsed, NaN as null, times as ISO text."""
        rows = self.frame.to_dicts()
        for row in rows:
            for k, v in row.items():
                row[k] = json.loads(v) if k in self.json_columns and isinstance(v, str) else _plain(v)
        return rows

    def csv(self) -> str:
        nested = [c for c, t in self.frame.schema.items() if t.is_nested()]
        df = self.frame.with_columns(
            pl.col(c).map_elements(lambda v: json.dumps(_plain(v)), return_dtype=pl.String) for c in nested)
        return df.write_csv()

    def table(self) -> str:
        with pl.Config(tbl_rows=-1, tbl_cols=-1, tbl_width_chars=10_000, fmt_str_lengths=80,
                       tbl_hide_dataframe_shape=True, tbl_hide_column_data_types=True,
                       float_precision=4):
            return str(self.frame)


def _plain(v):
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, (datetime, date, time)):
        return v.isoformat()
    if isinstance(v, timedelta):
        return v.total_seconds()
    if isinstance(v, Decimal):
        return float(v)
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if isinstance(v, pl.Series):
        return [_plain(x) for x in v.to_list()]
    return v


def _sql_of(query: str | Path) -> tuple[str, str]:
    """(label for errors, SQL text): a .sql file, or the query itself."""
    if isinstance(query, Path) or (query.strip().endswith(".sql") and "\n" not in query.strip()):
        path = Path(query)
        if not path.exists():
            raise WarehouseError(f"no query file {path}")
        return path.stem, path.read_text()
    return "query", query


def execute(query: str | Path, db: Path | DataRoot) -> Result:
    """Run a query (SQL text or a .sql file) read-only; the rows as polars, with the JSON columns named."""
    label, sql = _sql_of(query)
    con = connect_read_only(db)
    try:
        rel = con.sql(sql)
        if rel is None:  # a statement without rows (SET, PRAGMA ...)
            return Result(pl.DataFrame())
        json_cols = tuple(c for c, t in zip(rel.columns, rel.types) if str(t) == "JSON")
        return Result(rel.pl(), json_cols)
    except duckdb.Error as e:
        text = str(e).strip() or type(e).__name__
        if any(word in text for word in _REFUSED):
            text += (" — `ilsg sql` is read-only: it cannot write, read other files, attach databases, "
                     "install or load extensions, or change settings")
        elif isinstance(e, (duckdb.CatalogException, duckdb.BinderException)):
            text += _stale_hint(con)
        raise WarehouseError(f"{label} failed: {text}") from e
    finally:
        con.close()


def _stale_hint(con: duckdb.DuckDBPyConnection) -> str:
    """Where a query names a table, column or function the warehouse lacks because another commit
    loaded it (after a `git pull`): say so and how to reload it; else nothing."""
    from pipelines.paths import code_version

    try:
        loaded = con.execute("SELECT code_version, loaded_utc FROM warehouse_load").fetchone()
    except duckdb.Error:
        loaded = None
    here = code_version()
    if loaded is None or loaded[0].removesuffix("+dirty") == here.removesuffix("+dirty"):
        return ""
    return (f" — the warehouse was loaded by other code ({loaded[0][:12]}, {loaded[1]:%Y-%m-%d %H:%M} UTC) than "
            f"this checkout's ({here[:12]}), so its tables and functions may predate the query: reload it by "
            "materializing the `warehouse` asset (`make ui`, or `ilsg run --force`)")


def run_query(path_or_sql: str | Path, db: Path | DataRoot) -> pl.DataFrame:
    """The rows of a query (SQL text or a .sql file) over the warehouse, read-only."""
    return execute(path_or_sql, db).frame
