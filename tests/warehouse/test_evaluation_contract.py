"""The evaluation tables have one definition each (the pandera models in `pipelines.schemas`); the
warehouse's DDL holds exactly their columns, with types of the same kind."""

import duckdb
import pandera.polars as pa
import polars as pl
import pytest

from pipelines.schemas import EVALUATION_TABLES
from warehouse.load import schema_files
from warehouse.sources import EXPERIMENT_TABLES

#: A polars dtype's kind, as a DuckDB column of the warehouse must have it.
KINDS = {"int": ("BIGINT", "INTEGER", "UBIGINT", "UINTEGER"), "float": ("DOUBLE", "FLOAT"), "str": ("VARCHAR",),
         "bool": ("BOOLEAN",)}


def _kind(dtype: pl.DataType) -> str:
    if dtype.is_integer():
        return "int"
    if dtype.is_float():
        return "float"
    return {pl.String: "str", pl.Boolean: "bool"}[dtype.base_type()]


@pytest.fixture(scope="module")
def ddl() -> dict[str, dict[str, str]]:
    con = duckdb.connect(":memory:")
    for f in schema_files():
        con.execute(f.read_text())
    tables = {}
    for (table,) in con.execute("SELECT table_name FROM duckdb_tables()").fetchall():
        tables[table] = {c: t for c, t, *_ in con.execute(f"DESCRIBE {table}").fetchall()}
    return tables


@pytest.mark.parametrize("parquet", sorted(set(EVALUATION_TABLES) & set(EXPERIMENT_TABLES)))
def test_the_warehouse_ddl_holds_each_evaluation_table_as_its_model_defines_it(ddl, parquet):
    model: type[pa.DataFrameModel] = EVALUATION_TABLES[parquet]
    columns = model.to_schema().columns
    table = ddl[EXPERIMENT_TABLES[parquet]]
    assert set(table) - {"experiment"} == set(columns), EXPERIMENT_TABLES[parquet]
    for name, col in columns.items():
        kind = _kind(col.dtype.type)
        assert table[name] in KINDS[kind], f"{EXPERIMENT_TABLES[parquet]}.{name}: {table[name]} for a {kind}"


def test_every_table_an_evaluation_writes_has_its_model():
    from pipelines.evaluation.runs import EvaluationResult

    written = set(EvaluationResult.TABLES) | {"summary"}
    assert written == set(EVALUATION_TABLES)
