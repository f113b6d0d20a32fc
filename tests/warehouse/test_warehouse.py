"""The warehouse: idempotent loads, lineage back to the drop's hashes, canned queries, `ilsg sql`."""

from __future__ import annotations

import csv
import io
import json
import math

import dagster as dg
import numpy as np
import polars as pl
import pytest
from click.testing import CliRunner

from ilsg_assets.defs.resources import IlsgResource
from ilsg_assets.defs.warehouse.assets import UPSTREAM, warehouse
from ilsg_cli.main import cli
from models.tuning import rung_survival
from pipelines.learning.recipe import training_code
from pipelines.code_versions import code_fingerprint
from pipelines.paths import DataRoot
from warehouse.load import load_warehouse, schema_objects
from warehouse.query import WarehouseError, canned, canned_queries, execute, run_query

#: Student's t, 97.5 % quantile at one degree of freedom (two seeds).
T975_DF1 = 12.7062047
TABLE4 = ["ttc_mean", "ttc_std", "ttc_cv", "jerk_mean", "jerk_std", "jerk_cv", "time_headway_mean",
          "time_headway_std", "time_headway_cv", "near_miss_2s", "near_miss_05s", "collisions", "travel_time_mean",
          "emergency_braking", "emergency_braking_share"]


@pytest.fixture(scope="module")
def loaded(wh_root) -> dict:
    root = wh_root["root"]
    notes: list[str] = []
    first = load_warehouse(root, "smoke", notes=notes)
    return {**wh_root, "counts": first, "notes": notes}


def test_loading_twice_gives_the_same_rows(loaded):
    root, first = loaded["root"], loaded["counts"]
    second = load_warehouse(root, "smoke")
    assert second == first
    assert first["drops"] == 1 and first["drop_files"] == 3 and first["model_versions"] == 2
    assert first["tuning_trials"] == 3 and first["promotions"] == 2 and first["aliases"] == 2
    assert first["datasets"] == 2 and first["evaluation_curves"] == 1 and first["training_curves"] > 0
    # The incomplete experiment (no run.json) is left out, and said so.
    runs = run_query("SELECT experiment FROM evaluation_runs ORDER BY 1", root)["experiment"].to_list()
    assert runs == ["e1_methods", "e2_mixed_traffic", "e3_ablations", "e5_robustness", "e6_decision_time"]
    fingerprints = run_query("SELECT DISTINCT code_fingerprint FROM evaluation_runs", root)["code_fingerprint"]
    assert fingerprints.to_list() == [code_fingerprint()]  # the experiments' run.json, written by finish()
    assert any("e4_reward_weights" in n for n in loaded["notes"])
    # Every summary row of every experiment once: the lake's rows, not a multiple of them.
    lake = sum(pl.read_parquet(root.lake / "experiments" / e / "summary.parquet").height for e in runs
               if (root.lake / "experiments" / e / "summary.parquet").exists())
    assert second["evaluation_summaries"] == lake
    assert second["decision_times"] == 40
    assert run_query("SELECT count(*) AS n FROM warehouse_load", root)["n"][0] == 1


def test_a_reload_reflects_a_changed_source(loaded, tmp_path):
    """Rows follow their source: a promotion added later appears once; nothing else moves."""
    import shutil

    from models.registry import Registry

    root = DataRoot(tmp_path / "home")
    shutil.copytree(loaded["root"].registry, root.registry)
    before = load_warehouse(root, "smoke")
    reg = Registry(root)
    row = {"near_miss_2s": 0.0, "near_miss_05s": 0.0, "collisions": 0, "reached_line_share": 1.0,
           "travel_time_mean": 40.0, "shield_share": 0.02}
    assert reg.promote(loaded["bc"]["version"], "champion", row, row, idm=row)[0]
    after = load_warehouse(root, "smoke")
    assert after["promotions"] == before["promotions"] + 1
    assert {k: v for k, v in after.items() if k not in ("promotions",)} == \
        {k: v for k, v in before.items() if k not in ("promotions",)}
    hist = run_query(canned("champion_history"), root)
    assert hist["version"].to_list()[-1] == loaded["bc"]["version"]
    assert hist["previous"].to_list()[-1] == loaded["crr"]["version"]


def test_lineage_returns_the_drops_sha256_model_trial_profile_and_code(loaded):
    root, crr, study = loaded["root"], loaded["crr"], loaded["study"]
    lin = run_query(canned("lineage"), root)
    row = lin.filter((pl.col("experiment") == "e1_methods") & (pl.col("method") == "crr")
                     & (pl.col("drop_file") == "trajectories_csv")).row(0, named=True)
    assert row["drop_id"] == loaded["drop_id"]
    assert row["drop_sha256"] == loaded["sha256"]["trajectories.csv"] and row["drop_file_unchanged"]
    assert row["model_version"] == crr["version"] and row["model_sha256"] == crr["sha256"]
    assert row["dataset_id"] == loaded["dataset"].dataset_id and row["dataset_source"] == "mdp_dataset"
    assert (row["optuna_study"], row["optuna_trial"]) == ("crr", study.best_trial.number)
    assert row["optuna_trial_state"] == "COMPLETE" and row["optuna_trial_value"] == pytest.approx(study.best_value)
    run = json.loads((root.lake / "experiments/e1_methods/run.json").read_text())
    assert row["eval_profile"] == "smoke" and row["eval_code_version"] == run["code_version"]
    assert row["model_code_version"] == crr["code_version"] and row["model_profile"] == "smoke"
    # Each drop file once per summary row; a method without a model has one row and no drop.
    crr_e1 = lin.filter((pl.col("experiment") == "e1_methods") & (pl.col("method") == "crr"))
    assert sorted(crr_e1["drop_file"].to_list()) == sorted(f.replace(".", "_") for f in loaded["sha256"])
    idm = lin.filter((pl.col("experiment") == "e1_methods") & (pl.col("method") == "idm"))
    assert idm.height == 1 and idm["model_version"][0] is None and idm["drop_sha256"][0] is None
    # E3's variant rows find their model through the variant's own entry in run.json.
    e3 = lin.filter(pl.col("experiment") == "e3_ablations")
    assert e3.height == 3 and set(e3["model_version"]) == {crr["version"]}


def test_every_canned_query_runs(loaded):
    root = loaded["root"]
    names = canned_queries()
    assert {"method_comparison", "mpr_sweep", "champion_history", "lineage"} <= set(names)
    assert all(names.values()), "every canned query says what it answers"
    results = {n: run_query(canned(n), root) for n in names}
    assert all(df.height > 0 for df in results.values()), {n: df.height for n, df in results.items()}
    sweep = results["mpr_sweep"]
    assert sorted(set(sweep["mpr"])) == [0.5, 1.0] and set(sweep["vehicles_class"]) == {"CAV", "HDV"}
    assert results["champion_history"]["alias"].to_list() == ["champion", "challenger"]
    assert results["champion_history"]["candidate_shield_share"].to_list() == [0.02, 0.02]  # the gate's rows
    assert results["decision_time"]["method"].sort().to_list() == ["crr", "mpc"]
    assert results["decision_time"]["decisions"].to_list() == [20, 20]
    tuning = results["tuning_summary"].row(0, named=True)
    assert (tuning["trials"], tuning["complete"], tuning["pruned"]) == (3, 2, 1)
    assert tuning["best_trial"] == loaded["study"].best_trial.number and tuning["model_versions"] == "crr-v1"
    # How the pruner spent the study's budget, as models.tuning.rung_survival counts it.
    pruning, spent = results["tuning_pruning"], rung_survival(loaded["study"])
    assert pruning["epoch"].to_list() == [r["epoch"] for r in spent["rungs"]] == [0, 1]
    assert pruning["trials"].to_list() == [r["trials"] for r in spent["rungs"]] == [3, 2]
    assert pruning["share"].to_list() == pytest.approx([r["share"] for r in spent["rungs"]], abs=1e-4)
    assert pruning["of_previous"][1] == pytest.approx(spent["rungs"][1]["of_previous"], abs=1e-4)
    assert pruning["epochs_per_trial"][0] == pytest.approx(spent["epochs_per_trial"], abs=1e-3)
    robust = results["robustness"]
    assert robust["fault"].to_list() == ["none", "v2v_loss"] and robust["fault_config"][1] is not None
    abl = results["ablations"].row(0, named=True)
    assert (abl["variant"], abl["model_version"], abl["mdp_variant"]) == ("full", "crr-v1", "full")


def test_method_comparison_has_one_row_per_method_and_t_intervals_over_seeds(loaded):
    root = loaded["root"]
    mc = run_query(canned("method_comparison"), root)
    assert mc["method"].to_list() == ["crr", "bc", "glosa", "idm"]  # the paper's order
    assert set(TABLE4) <= set(mc.columns)
    assert {"ttc_mean_lo", "ttc_mean_hi", "collisions_per_episode_lo", "near_miss_2s_hi"} <= set(mc.columns)
    # Point estimates are the summary's (all vehicle-steps pooled) ...
    summary = pl.read_parquet(root.lake / "experiments/e1_methods/summary.parquet").filter("is_cav")
    for row in mc.iter_rows(named=True):
        s = summary.filter(pl.col("method") == row["method"]).row(0, named=True)
        for col in TABLE4:
            if s[col] is None or math.isnan(s[col]):  # undefined (a CV of mean 0): NULL in SQL
                assert row[col] is None, (row["method"], col)
            else:
                assert row[col] == pytest.approx(s[col]), (row["method"], col)
    # ... and the interval is the t-interval of the per-episode means over the seeds.
    episodes = pl.read_parquet(root.lake / "experiments/e1_methods/episodes.parquet").filter("is_cav")
    idm = mc.filter(pl.col("method") == "idm").row(0, named=True)
    for metric in ("ttc_mean", "jerk_mean", "near_miss_2s"):
        x = episodes.filter(pl.col("method") == "idm")[metric].to_numpy()
        assert idm["seeds"] == len(x) == 2
        half = T975_DF1 * x.std(ddof=1) / np.sqrt(len(x))
        assert idm[f"{metric}_lo"] == pytest.approx(x.mean() - half, rel=1e-4, abs=1e-12), metric
        assert idm[f"{metric}_hi"] == pytest.approx(x.mean() + half, rel=1e-4, abs=1e-12), metric
    assert (mc["ttc_mean_lo"] <= mc["ttc_mean_hi"]).all()


def test_a_fresh_root_gives_empty_tables_and_every_query_runs(tmp_path):
    root = DataRoot(tmp_path / "fresh")
    counts = load_warehouse(root, "smoke")
    assert set(counts) == set(schema_objects()["TABLE"] + schema_objects()["VIEW"])
    assert all(n == 0 for t, n in counts.items()
               if t not in ("student_t_975", "metric_range", "drive_criteria", "warehouse_load"))
    for name in canned_queries():
        assert run_query(canned(name), root).height == 0


def test_the_interval_view_keeps_a_share_within_0_and_1_as_the_report_does(tmp_path):
    import duckdb

    from pipelines.metrics import SHARES
    from pipelines.reports.tables import ci_over_seeds

    root = DataRoot(tmp_path / "fresh")
    load_warehouse(root, "smoke")
    ranges = run_query("SELECT metric, lower, upper FROM metric_range", root)
    assert set(ranges.filter(pl.col("upper") == 1.0)["metric"]) == set(SHARES) & set(ranges["metric"])
    assert (ranges["lower"] == 0.0).all() and {"reached_line_share", "travel_time_mean"} <= set(ranges["metric"])
    con = duckdb.connect(str(root.warehouse))  # two episodes of one method, as a load would write them
    con.execute("INSERT INTO evaluation_episodes (experiment, eval_id, method, seed, is_cav, reached_line_share, "
                "travel_time_mean) VALUES ('e5_robustness', 'a', 'crr', 0, true, 0.1, 40), "
                "('e5_robustness', 'b', 'crr', 1, true, 1.0, 300)")
    con.close()
    got = {r["metric"]: r for r in run_query("SELECT metric, lo, hi FROM evaluation_intervals", root).iter_rows(named=True)}
    seeds = pl.DataFrame({"method": ["crr", "crr"], "seed": [0, 1], "reached_line_share": [0.1, 1.0],
                          "travel_time_mean": [40.0, 300.0]})
    report = ci_over_seeds(seeds, ["method"], ["reached_line_share", "travel_time_mean"]).row(0, named=True)
    assert (got["reached_line_share"]["lo"], got["reached_line_share"]["hi"]) == (0.0, 1.0)
    for m in ("reached_line_share", "travel_time_mean"):
        assert got[m]["lo"] == pytest.approx(report[f"{m}_lo"]) and got[m]["hi"] == pytest.approx(report[f"{m}_hi"])
    # One seed: no interval at all, as in the report (not [0, 1] or [0, inf]).
    con = duckdb.connect(str(root.warehouse))
    con.execute("INSERT INTO evaluation_episodes (experiment, eval_id, method, seed, is_cav, reached_line_share, "
                "travel_time_mean) VALUES ('e1_methods', 'c', 'idm', 0, true, 1.0, 40)")
    con.close()
    one = run_query("SELECT metric, lo, hi FROM evaluation_intervals WHERE experiment = 'e1_methods'", root)
    assert one.height and one["lo"].is_null().all() and one["hi"].is_null().all()


def test_the_queries_say_whether_each_row_drives_by_drive_checks_criteria(loaded, tmp_path):
    import duckdb

    from pipelines.evaluation import acceptance

    criteria = run_query("SELECT * FROM drive_criteria", loaded["root"]).row(0, named=True)
    assert criteria == {"reached_min": acceptance.REACHED_MIN, "reached_margin": acceptance.REACHED_MARGIN,
                        "travel_time_ratio": acceptance.TRAVEL_TIME_RATIO, "shield_max": acceptance.SHIELD_MAX}
    law = run_query("SELECT law_drove(0.2) AS over, law_drove(0.1) AS at, law_drove(NULL) AS unknown",
                    loaded["root"]).row(0, named=True)
    assert law == {"over": True, "at": False, "unknown": None}
    # On the real runs: the same verdict as `acceptance.drives` on the query's own columns.
    robust = run_query(canned("robustness"), loaded["root"])
    ref = robust.filter(pl.col("fault") == "none").row(0, named=True)
    assert robust["drives"].to_list() == [acceptance.drives(r, ref) for r in robust.iter_rows(named=True)]
    assert robust["law_drove"].to_list() == [None if s is None else not acceptance.within_shield_limit(s)
                                             for s in robust["shield_share"]]
    # A fault and a variant whose CAVs stall, against their references.
    root = DataRoot(tmp_path / "fresh")
    load_warehouse(root, "smoke")
    con = duckdb.connect(str(root.warehouse))
    con.execute("INSERT INTO evaluation_summaries (experiment, method, variant, fault, is_cav, reached_line_share, "
                "travel_time_mean) VALUES ('e5_robustness', 'crr', NULL, 'none', true, 1.0, 40), "
                "('e5_robustness', 'crr', NULL, 'v2i_loss', true, 0.08, 300), "
                "('e5_robustness', 'crr', NULL, 'delay2', true, 0.99, 49), "
                "('e3_ablations', 'crr', 'full', 'none', true, 1.0, 40), "
                "('e3_ablations', 'crr', 'spat_minus', 'none', true, 1.0, 51)")
    # E2: CAV rows against MPR 0 of the same volume (every vehicle IDM); HDV rows are not judged.
    con.execute("INSERT INTO evaluation_summaries (experiment, method, mpr, volume, variant, fault, is_cav, "
                "reached_line_share, travel_time_mean) VALUES "
                "('e2_mixed_traffic', 'crr', 0.0, 'high', 'default', 'none', false, 1.0, 43), "
                "('e2_mixed_traffic', 'crr', 0.5, 'high', 'default', 'none', true, 1.0, 44), "
                "('e2_mixed_traffic', 'crr', 0.5, 'high', 'default', 'none', false, 1.0, 46), "
                "('e2_mixed_traffic', 'crr', 1.0, 'high', 'default', 'none', true, 0.5, 90), "
                "('e2_mixed_traffic', 'crr', 1.0, 'high', 'default', 'none', false, 1.0, 54.3), "
                "('e2_mixed_traffic', 'crr', 1.0, 'low', 'default', 'none', true, 1.0, 38)")
    con.execute("INSERT INTO evaluation_models (experiment, method, variant, mdp_variant, w1, w2, w3) VALUES "
                "('e3_ablations', 'crr', 'full', 'full', 1, 1, 1), ('e3_ablations', 'crr', 'spat_minus', 'spat_minus', 1, 1, 1)")
    con.close()
    robust = run_query(canned("robustness"), root)
    assert dict(zip(robust["fault"], robust["drives"])) == {"none": True, "delay2": True, "v2i_loss": False}
    abl = run_query(canned("ablations"), root)
    assert dict(zip(abl["variant"], abl["drives"])) == {"full": True, "spat_minus": False}  # creeps: 51 > 1.25 x 40
    sweep = run_query(canned("mpr_sweep"), root)
    # MPR 1's HDVs (the turning vehicles, 54.3 > 1.25 x 43) are not judged, nor CAVs without an MPR 0 row.
    assert {(r["volume"], r["mpr"], r["vehicles_class"]): r["drives"] for r in sweep.iter_rows(named=True)} == {
        ("high", 0.0, "HDV"): None, ("high", 0.5, "CAV"): True, ("high", 0.5, "HDV"): None,
        ("high", 1.0, "CAV"): False, ("high", 1.0, "HDV"): None, ("low", 1.0, "CAV"): None}
    # `ilsg drive-check` (and `ilsg run`'s summary) name them beside E1's acceptance.
    from ilsg_cli.main import _not_driving_lines, _not_driving_rows, _row_label

    rows, judged, failed = _not_driving_rows(root)
    assert [(r["experiment"], _row_label(r)) for r in rows] == [
        ("e2_mixed_traffic", "MPR 1, volume high (CAVs)"), ("e3_ablations", "spat_minus"),
        ("e5_robustness", "v2i_loss")]
    assert (judged, failed) == (2 + 2 + 3, [])
    lines = _not_driving_lines(root)
    assert "e5_robustness: crr v2i_loss: reached 8.0 %, zone travel time 300.0 s" in lines
    assert "e2_mixed_traffic: crr MPR 1, volume high (CAVs): reached 50.0 %, zone travel time 90.0 s" in lines
    res = CliRunner().invoke(cli, ["--home", str(loaded["root"].home), "drive-check", "--json"])
    assert res.exit_code == 1, res.output  # bcq and td3 are not in this E1
    listed = {(r["experiment"], _row_label(r)) for r in json.loads(res.output)["experiments_not_driving"]}
    abl = run_query(canned("ablations"), loaded["root"])
    assert listed == {(r["experiment"], r["variant"]) for r in abl.filter(~pl.col("drives")).iter_rows(named=True)} | {
        ("e5_robustness", r["fault"]) for r in run_query(canned("robustness"), loaded["root"]).filter(~pl.col("drives"))
        .iter_rows(named=True)}
    # The fixture's E2 has no MPR 0 row: nothing to judge its CAVs against.
    assert run_query(canned("mpr_sweep"), loaded["root"])["drives"].is_null().all()


def test_queries_are_read_only_and_fail_naming_the_query(loaded, tmp_path):
    root = loaded["root"]
    with pytest.raises(WarehouseError, match="read-only"):
        execute("CREATE TABLE x (a INTEGER)", root)
    bad = tmp_path / "broken.sql"
    bad.write_text("SELECT no_such_column FROM drops")
    with pytest.raises(WarehouseError, match="broken failed"):
        run_query(bad, root)
    with pytest.raises(WarehouseError, match="no canned query 'nope'; known: ablations"):
        canned("nope")
    with pytest.raises(WarehouseError, match="no warehouse at"):
        run_query("SELECT 1", DataRoot(tmp_path / "none"))
    with pytest.raises(WarehouseError) as loaded_here:  # loaded by this checkout: no stale-warehouse hint
        run_query("SELECT no_such_function(1)", root)
    assert "loaded by other code" not in str(loaded_here.value)


def test_a_query_the_warehouse_predates_says_to_reload_it(tmp_path):
    """After a `git pull`, a canned query may name what the old load did not create (a new
    function or column): the error says which code loaded the warehouse and how to reload it."""
    import duckdb

    root = DataRoot(tmp_path)
    load_warehouse(root, "smoke")
    con = duckdb.connect(str(root.warehouse))
    con.execute("UPDATE warehouse_load SET code_version = 'abcdef1234567890'")
    con.execute("DROP MACRO law_drove")  # as a load by older code left it
    con.close()
    with pytest.raises(WarehouseError, match=r"(?s)robustness failed: .*law_drove.* loaded by other code \(abcdef123456, "
                                             r".*reload it by materializing the `warehouse` asset"):
        run_query(canned("robustness"), root)
    # A refused statement is not a stale warehouse.
    with pytest.raises(WarehouseError) as refused:
        execute("CREATE TABLE x (a INTEGER)", root)
    assert "read-only" in str(refused.value) and "loaded by other code" not in str(refused.value)


def test_ilsg_sql_formats_and_errors(loaded, tmp_path):
    home = str(loaded["root"].home)
    run = CliRunner().invoke
    res = run(cli, ["--home", home, "sql", "--query", "method_comparison", "--format", "json"])
    assert res.exit_code == 0, res.output
    rows = json.loads(res.output)
    assert isinstance(rows, list) and all(isinstance(r, dict) for r in rows)
    assert [r["method"] for r in rows] == ["crr", "bc", "glosa", "idm"] and "ttc_mean_lo" in rows[0]
    res = run(cli, ["--home", home, "sql", "SELECT version, seeds FROM model_versions ORDER BY version",
                    "--format", "json"])
    assert json.loads(res.output) == [{"version": "bc-v1", "seeds": [0]}, {"version": "crr-v1", "seeds": [0]}]
    res = run(cli, ["--home", home, "sql", "SELECT version, precision, training_code FROM model_versions ORDER BY version",
                    "--format", "json"])
    assert json.loads(res.output) == [{"version": "bc-v1", "precision": "fp32", "training_code": None},
                                      {"version": "crr-v1", "precision": "fp32", "training_code": training_code()}]
    res = run(cli, ["--home", home, "sql", "--query", "lineage", "--format", "csv"])
    table = list(csv.DictReader(io.StringIO(res.output)))
    assert res.exit_code == 0 and loaded["sha256"]["trajectories.csv"] in {r["drop_sha256"] for r in table}
    res = run(cli, ["--home", home, "sql", "SELECT drop_id, file FROM drop_files ORDER BY file"])
    assert res.exit_code == 0 and "trajectories_csv" in res.output and loaded["drop_id"] in res.output
    listed = run(cli, ["--home", home, "sql", "--list"])
    assert all(name in listed.output for name in ("method_comparison", "mpr_sweep", "champion_history", "lineage"))
    res = run(cli, ["--home", home, "sql", "--query", "nope"])
    assert res.exit_code == 1 and "no canned query 'nope'" in res.output
    res = run(cli, ["--home", home, "sql", "SELECT * FROM no_such_table"])
    assert res.exit_code == 1 and "query failed" in res.output and "no_such_table" in res.output
    res = run(cli, ["--home", str(tmp_path / "empty"), "sql", "--query", "lineage"])
    assert res.exit_code == 1 and "no warehouse at" in res.output
    assert run(cli, ["--home", home, "sql"]).exit_code == 2


def test_the_warehouse_asset_loads_and_reports_rows(wh_root):
    result = dg.materialize([warehouse], resources={"ilsg": IlsgResource(home=str(wh_root["root"].home),
                                                                         profile="smoke")})
    assert result.success
    meta = result.asset_materializations_for_node("warehouse")[0].metadata
    counts = meta["row_counts"].data
    assert counts["drops"] == 1 and counts["model_versions"] == 2 and meta["lineage_rows"].value > 0
    assert "crr" in meta["method_comparison"].value and meta["path"].path.endswith("warehouse.duckdb")
    spec = warehouse.specs_by_key[dg.AssetKey("warehouse")]
    assert spec.group_name == "warehouse" and spec.kinds == {"duckdb"}
    assert {d.asset_key.to_user_string() for d in spec.deps} == set(UPSTREAM)


def test_the_project_definitions_hold_the_warehouse_downstream_of_everything_it_reads():
    from ilsg_assets.definitions import defs

    d = defs()
    dg.Definitions.validate_loadable(d)
    graph = d.resolve_asset_graph()
    assert {k.to_user_string() for k in graph.get(dg.AssetKey("warehouse")).parent_keys} == set(UPSTREAM)
