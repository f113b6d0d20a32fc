"""The whole asset graph on the smoke profile, through the main job on a real instance: every
experiment, the report and the warehouse; then a second drop brought up to date by the sensor and
declarative automation without recomputing the first drop."""

from __future__ import annotations

import json

import dagster as dg
import duckdb
import pytest
from click.testing import CliRunner

from ilsg_assets.definitions import defs as load_defs
from ilsg_assets.defs.ingest.sensors import landing_sensor
from ilsg_assets.instance import instance_for, prepare_dagster_home
from ilsg_assets.defs.resources import IlsgResource
from ilsg_cli.main import cli
from models.registry import Registry
from pipelines.experiments import EXPERIMENTS, computed_by_other_code, experiment_dir
from pipelines.methods import METHODS
from pipelines.code_versions import code_fingerprint
from pipelines.paths import DataRoot
from tests.conftest import copy_drop

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def graph_root(tmp_path_factory):
    return DataRoot(tmp_path_factory.mktemp("graph_home"))


@pytest.fixture(scope="module")
def graph_run(graph_root):
    """`ilsg --profile smoke run` from an empty data root, once for the module (the expensive part)."""
    with pytest.MonkeyPatch.context() as mp:
        mp.delenv("DAGSTER_HOME", raising=False)  # the main job puts the instance under the data root
        res = CliRunner().invoke(cli, ["--home", str(graph_root.home), "--profile", "smoke", "run"])
    return res


def test_the_main_job_materializes_the_whole_graph_and_prints_the_e1_table(graph_root, graph_run, monkeypatch):
    monkeypatch.setenv("ILSG_HOME", str(graph_root.home))
    assert graph_run.exit_code == 0, graph_run.output
    root = graph_root
    assert (root.dagster / "dagster.yaml").exists()
    (drop,) = [p.name for p in root.landing.iterdir()]
    assert drop == "synthetic_s7"  # landing/ was empty: a synthetic drop first
    assert str(root.lake_partition("raw_trajectories", drop)) in graph_run.output
    out = graph_run.output
    assert "E1 — method comparison" in out and str(root.reports / "report.md") in out and str(root.warehouse) in out
    for method in METHODS:
        assert f"│ {method} " in out, method
    for name in (e.name for e in EXPERIMENTS):
        run = json.loads((experiment_dir(root, name) / "run.json").read_text())
        assert run["experiment"] == name and run["profile"] == "smoke"
    e1 = json.loads((experiment_dir(root, "e1_methods") / "run.json").read_text())
    assert set(e1["methods"]) == set(METHODS)
    reg = Registry(root)
    assert {c["algorithm"] for c in reg.list()} == {"crr", "bc", "bcq", "td3"}
    champion = reg.card("champion")
    assert champion["algorithm"] == "crr" and champion["optuna"]["study"].startswith("crr-")
    assert champion["evaluation_curve"], "the training curve in SUMO is kept with the version"
    # The variants trained as long as the champion: the one with its own MDP is the champion, not retrained.
    e3 = json.loads((experiment_dir(root, "e3_ablations") / "run.json").read_text())["variants"]
    e4 = json.loads((experiment_dir(root, "e4_reward_weights") / "run.json").read_text())["variants"]
    assert e3["full"]["model_version"] == champion["version"] and e3["full"]["reused"]
    assert not any(v["reused"] for n, v in e3.items() if n != "full")
    assert [v["model_version"] for v in e4.values()] == [champion["version"]] and all(v["reused"] for v in e4.values())
    report = root.reports / "report.md"
    assert report.exists()
    pngs = list(root.reports.rglob("*.png"))
    assert len(pngs) >= 8 and all(p.read_bytes()[:8] == PNG for p in pngs)
    with duckdb.connect(str(root.warehouse), read_only=True) as con:
        methods = {r[0] for r in con.execute("SELECT method FROM evaluation_summaries WHERE experiment = 'e1_methods'").fetchall()}
    assert methods == set(METHODS)
    # The study's materialization says how the pruner spent its budget, rung by rung.
    with dg.DagsterInstance.from_config(str(prepare_dagster_home(root))) as instance:
        meta = instance.get_latest_materialization_event(dg.AssetKey("crr_tuning")).asset_materialization.metadata
    assert "| after epoch | trials evaluated |" in meta["pruning"].value and "epochs per finished trial" in meta["pruning"].value


def test_with_nothing_to_run_the_main_job_names_the_results_of_other_code(graph_root, graph_run, monkeypatch):
    """After a pull, results of the previous code must not read as this code's without a word."""
    monkeypatch.setenv("ILSG_HOME", str(graph_root.home))
    monkeypatch.setenv("DAGSTER_HOME", str(prepare_dagster_home(graph_root)))
    assert graph_run.exit_code == 0
    assert computed_by_other_code(graph_root) == {}  # all of it is this checkout's
    run_json = experiment_dir(graph_root, "e5_robustness") / "run.json"
    original = run_json.read_text()
    recorded = json.loads(original)
    assert recorded["code_fingerprint"] == code_fingerprint()
    try:
        # Another commit with the same code (a README change): nothing to say.
        run_json.write_text(json.dumps({**recorded, "code_version": "0123456789abcdef0123"}))
        assert computed_by_other_code(graph_root) == {}
        # Other code: named, with its commit.
        run_json.write_text(json.dumps({**recorded, "code_version": "0123456789abcdef0123",
                                        "code_fingerprint": "f" * 16}))
        assert computed_by_other_code(graph_root) == {"e5_robustness": "0123456789abcdef0123"}
        # Recorded before fingerprints were: compared by its commit.
        legacy = {k: v for k, v in recorded.items() if k != "code_fingerprint"}
        run_json.write_text(json.dumps(legacy))
        assert computed_by_other_code(graph_root) == {}
        run_json.write_text(json.dumps({**legacy, "code_version": "0123456789abcdef0123"}))
        assert computed_by_other_code(graph_root) == {"e5_robustness": "0123456789abcdef0123"}
        res = CliRunner().invoke(cli, ["--home", str(graph_root.home), "--profile", "smoke", "run"])
        assert res.exit_code == 0 and "nothing to run" in res.output
        note = next(line for line in res.output.splitlines() if "other code" in line)
        assert "e5_robustness" in note and "0123456789ab" in note and "--force" in note
        assert "e1_methods" not in note
    finally:
        run_json.write_text(original)


def test_a_second_drop_updates_everything_downstream_but_not_the_first_drop(graph_root, graph_run, small_drop,
                                                                              monkeypatch):
    monkeypatch.setenv("ILSG_HOME", str(graph_root.home))
    monkeypatch.setenv("ILSG_PROFILE", "smoke")
    monkeypatch.setenv("DAGSTER_HOME", str(prepare_dagster_home(graph_root)))
    assert graph_run.exit_code == 0
    # Nothing new: the main job says so and runs nothing.
    again = CliRunner().invoke(cli, ["--home", str(graph_root.home), "--profile", "smoke", "run"])
    assert again.exit_code == 0 and "nothing to run" in again.output and "up to date" in again.output
    first = "synthetic_s7"
    defs = load_defs()
    instance = instance_for(graph_root)
    # With everything up to date, automation asks for nothing (this evaluation is the cursor's start).
    before = dg.evaluate_automation_conditions(defs=defs, instance=instance)
    assert before.total_requested == 0
    copy_drop(small_drop, graph_root.landing, "second_drop")
    # The landing sensor asks for one run of the new drop only.
    ctx = dg.build_sensor_context(instance=instance, definitions=defs, cursor=json.dumps([first]),
                                  resources={"ilsg": IlsgResource(home=str(graph_root.home))})
    sensed = landing_sensor(ctx)
    assert [r.partition_key for r in sensed.run_requests] == ["second_drop"]
    instance.add_dynamic_partitions("drops", ["second_drop"])
    run = defs.resolve_job_def("drop_job").execute_in_process(instance=instance, partition_key="second_drop")
    assert run.success
    # Declarative automation then requests the whole chain downstream, and none of the first drop's partitions.
    evaluation = dg.evaluate_automation_conditions(defs=defs, instance=instance, cursor=before.cursor)
    for key in ("mdp_dataset", "crr_tuning", "crr_policy", "bc_policy", "bcq_policy", "td3_policy", "champion",
                *(e.name for e in EXPERIMENTS), "report", "warehouse"):
        assert evaluation.get_num_requested(dg.AssetKey(key)) == 1, key
    for key in ("raw_trajectories", "mdp_transitions"):
        assert first not in evaluation.get_requested_partitions(dg.AssetKey(key))
