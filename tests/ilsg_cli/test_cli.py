"""The command line, run as a user would."""

from __future__ import annotations

import json

import polars as pl
from click.testing import CliRunner

from ilsg_cli.main import cli
from pipelines import citysim
from pipelines.paths import DataRoot
from tests.conftest import copy_drop


def test_validate_prints_a_summary_or_the_problem(tiny_drop):
    ok = CliRunner().invoke(cli, ["validate", str(tiny_drop)])
    assert ok.exit_code == 0, ok.output
    summary = json.loads(ok.output)
    assert summary["drop_id"] == "tiny" and summary["rows"] == 300
    (tiny_drop / citysim.DROP_META_FILE).write_text("{")
    bad = CliRunner().invoke(cli, ["validate", str(tiny_drop)])
    assert bad.exit_code == 1
    assert "drop.json" in bad.output and "malformed JSON" in bad.output


def test_synth_writes_a_drop_that_validates(tmp_path):
    out = tmp_path / "landing" / "cli_drop"
    res = CliRunner().invoke(cli, ["synth", "--minutes", "0.5", "--seed", "5", "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert "trajectories" in res.output
    assert CliRunner().invoke(cli, ["validate", str(out)]).exit_code == 0


def test_main_job_generates_a_drop_when_landing_is_empty_and_ingests_every_drop(tmp_path, small_drop, monkeypatch):
    home = tmp_path / "home"
    monkeypatch.delenv("DAGSTER_HOME")  # the main job puts the instance under the data root
    res = CliRunner().invoke(cli, ["--home", str(home), "--profile", "smoke", "run"])
    assert res.exit_code == 0, res.output
    root = DataRoot(home)
    assert (root.dagster / "dagster.yaml").exists()
    (drop,) = [p.name for p in root.landing.iterdir()]
    assert drop == "synthetic_s7"
    assert pl.read_parquet(root.lake_partition("raw_trajectories", drop)).height > 0
    assert str(root.lake_partition("raw_trajectories", drop)) in res.output
    # A second drop lands: the next run ingests it too, and re-runs the first idempotently.
    copy_drop(small_drop, root.landing, "second", max_rows=500)
    res = CliRunner().invoke(cli, ["--home", str(home), "--profile", "smoke", "run"])
    assert res.exit_code == 0, res.output
    assert pl.read_parquet(root.lake_partition("raw_trajectories", "second")).height == 500
