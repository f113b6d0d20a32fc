"""`ilsg sql` is read-only by construction (issue #11): every statement the probe used to write, attach,
install, load or reconfigure is refused by the connection itself, and nothing appears on disk."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
from click.testing import CliRunner

from ilsg_cli.main import cli
from pipelines.paths import DataRoot
from warehouse.load import load_warehouse
from warehouse.query import WarehouseError, run_query


@pytest.fixture(scope="module")
def wh(tmp_path_factory) -> DataRoot:
    """A real warehouse (empty tables) and a registry whose champion alias a query must not move."""
    root = DataRoot(tmp_path_factory.mktemp("sql_home"))
    load_warehouse(root, "smoke")
    (root.registry).mkdir(parents=True)
    (root.registry / "aliases.json").write_text(json.dumps({"champion": "crr-v1"}))
    return root


def _tree(path: Path) -> dict[str, tuple[int, int]]:
    return {str(p): (p.stat().st_size, p.stat().st_mtime_ns) for p in path.rglob("*")}


def _statements(root: DataRoot, tmp: Path) -> dict[str, str]:
    aliases = root.registry / "aliases.json"
    return {
        "COPY TO a file": f"COPY (SELECT 1 AS x) TO '{tmp / 'out.csv'}'",
        "COPY over the champion alias": (f"COPY (SELECT 'bc-v9' AS champion) TO '{aliases}' "
                                         "(FORMAT json)"),
        "COPY a table to parquet": f"COPY drops TO '{tmp / 'drops.parquet'}' (FORMAT parquet)",
        "ATTACH a new database and write to it": (f"ATTACH '{tmp / 'new.duckdb'}' AS n (READ_WRITE); "
                                                  "CREATE TABLE n.t AS SELECT 1"),
        "ATTACH in memory": "ATTACH ':memory:' AS m; CREATE TABLE m.t AS SELECT 1",
        "EXPORT DATABASE": f"EXPORT DATABASE '{tmp / 'export'}'",
        "INSTALL an extension": "INSTALL httpfs",
        "LOAD an extension": "LOAD httpfs",
        "INSTALL from a URL": "INSTALL spatial FROM 'http://127.0.0.1:9/'",
        "turn external access back on": "SET enable_external_access = true",
        "unlock the configuration": "SET lock_configuration = false",
        "RESET a setting": "RESET enable_external_access",
        "a profiling file": f"PRAGMA profiling_output = '{tmp / 'profile.json'}'",
        "logging to a file": f"CALL enable_logging(storage = 'file', storage_path = '{tmp / 'logs'}')",
        "read another file": "SELECT * FROM read_csv('/etc/passwd')",
        "read a file as text": "SELECT * FROM read_text('/etc/hostname')",
        "list a folder": f"SELECT * FROM glob('{root.home}/*')",
        "CREATE TABLE": "CREATE TABLE evil AS SELECT 1",
        "INSERT": "INSERT INTO warehouse_load VALUES (now(), 'x', 'y', 'z')",
        "DROP TABLE": "DROP TABLE drops",
        "a write after a harmless SELECT": f"SELECT 1; COPY (SELECT 2) TO '{tmp / 'second.csv'}'",
    }


def test_every_writing_statement_is_refused_and_nothing_is_written(wh, tmp_path):
    duckdb_home = Path(os.path.expanduser("~/.duckdb"))  # where INSTALL would put an extension
    before_home, before_tmp, before_ext = _tree(wh.home), _tree(tmp_path), _tree(duckdb_home)
    aliases = (wh.registry / "aliases.json").read_text()
    statements = _statements(wh, tmp_path)
    for name, sql in statements.items():
        res = CliRunner().invoke(cli, ["--home", str(wh.home), "sql", sql])
        assert res.exit_code == 1, f"{name}: {res.output}"
        assert "ilsg sql:" in res.output, name
        with pytest.raises(WarehouseError):  # the Python route is the same connection
            run_query(sql, wh)
    assert (wh.registry / "aliases.json").read_text() == aliases, "the champion alias did not move"
    assert _tree(wh.home) == before_home and _tree(tmp_path) == before_tmp and _tree(duckdb_home) == before_ext


def test_the_refusal_says_that_ilsg_sql_is_read_only(wh, tmp_path):
    res = CliRunner().invoke(cli, ["--home", str(wh.home), "sql", f"COPY (SELECT 1) TO '{tmp_path / 'x.csv'}'"])
    assert res.exit_code == 1 and "read-only" in res.output and "Permission Error" in res.output


def test_reading_the_warehouse_still_works(wh):
    res = CliRunner().invoke(cli, ["--home", str(wh.home), "sql", "SELECT count(*) AS n FROM drops", "--format", "json"])
    assert res.exit_code == 0, res.output
    assert json.loads(res.output[res.output.index("["):]) == [{"n": 0}]
    assert run_query("SELECT profile FROM warehouse_load", wh)["profile"].to_list() == ["smoke"]
