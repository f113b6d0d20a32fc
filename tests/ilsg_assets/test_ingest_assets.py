"""The ingest layer on a real Dagster instance: sensor, partitions, materialization, checks."""

from __future__ import annotations

import gzip
import json
import shutil

import dagster as dg
import polars as pl
import pytest
from click.testing import CliRunner

from ilsg_assets.defs.ingest.assets import raw_drop
from ilsg_assets.defs.ingest.checks import raw_signal_timing_schema, raw_trajectories_schema
from ilsg_assets.defs.ingest.partitions import drops_partitions
from ilsg_assets.defs.ingest.sensors import landing_sensor
from ilsg_assets.defs.resources import IlsgResource
from ilsg_assets.definitions import defs
from ilsg_cli.main import cli as cli_main
from pipelines import citysim
from pipelines.drops.ingest import file_sha256, lake_hashes
from pipelines.paths import DataRoot
from tests.conftest import copy_drop
from tests.ilsg_assets.writers import hold_lock_elsewhere


@pytest.fixture
def home(tmp_path) -> DataRoot:
    root = DataRoot(tmp_path / "home")
    root.landing.mkdir(parents=True)
    return root


def _evaluate(instance, root, cursor=None):
    ctx = dg.build_sensor_context(instance=instance, cursor=cursor, definitions=defs(),
                                  resources={"ilsg": IlsgResource(home=str(root.home))})
    return landing_sensor(ctx), ctx


def test_sensor_adds_a_partition_once_and_ignores_incomplete_folders(home, small_drop):
    copy_drop(small_drop, home.landing, "drop_a", max_rows=200)
    (home.landing / "drop_b").mkdir()  # still being copied: no drop.json yet
    (home.landing / "drop_b" / citysim.TRAJECTORIES_FILE).write_text("frameNum\n")
    with dg.instance_for_test() as instance:
        result, _ = _evaluate(instance, home)
        assert [r.partition_key for r in result.run_requests] == ["drop_a"]
        assert result.run_requests[0].run_key == "drop:drop_a"
        (add,) = result.dynamic_partitions_requests
        assert add.partition_keys == ["drop_a"] and add.partitions_def_name == drops_partitions.name
        # build_sensor_context does not apply the add request; the daemon would.
        instance.add_dynamic_partitions(drops_partitions.name, ["drop_a"])
        again, _ = _evaluate(instance, home, cursor=result.cursor)
        assert isinstance(again, dg.SkipReason)
        # drop_b completes: it is requested now, and drop_a is not requested again.
        copy_drop(small_drop, home.landing / "tmp", "drop_b", max_rows=200)
        shutil.rmtree(home.landing / "drop_b")
        shutil.move(home.landing / "tmp" / "drop_b", home.landing / "drop_b")
        third, _ = _evaluate(instance, home, cursor=result.cursor)
        assert [r.partition_key for r in third.run_requests] == ["drop_b"]
        assert sorted(json.loads(third.cursor)) == ["drop_a", "drop_b"]


def _materialize(instance, root, key):
    return dg.materialize(
        [raw_drop, raw_trajectories_schema, raw_signal_timing_schema],
        partition_key=key, instance=instance, raise_on_error=False,
        resources={"ilsg": IlsgResource(home=str(root.home))},
    )


def test_materializing_a_drop_writes_validated_partitions_with_lineage(home, small_drop):
    copy_drop(small_drop, home.landing, "drop_a")
    with dg.instance_for_test() as instance:
        instance.add_dynamic_partitions(drops_partitions.name, ["drop_a"])
        result = _materialize(instance, home, "drop_a")
        assert result.success
        traj = pl.read_parquet(home.lake_partition("raw_trajectories", "drop_a"))
        assert traj.height == pl.read_csv(small_drop / citysim.TRAJECTORIES_FILE).height
        manifest = pl.read_parquet(home.lake_partition("drop_manifest", "drop_a"))
        assert manifest["sha256_trajectories_csv"][0] == file_sha256(home.landing / "drop_a" / citysim.TRAJECTORIES_FILE)
        mat = instance.get_latest_materialization_event(dg.AssetKey("raw_trajectories")).asset_materialization
        assert mat.partition == "drop_a"
        md = mat.metadata
        assert md["dagster/row_count"].value == traj.height
        assert md["vehicles"].value == traj["car_id"].n_unique()
        assert md["sha256 trajectories.csv"].value == manifest["sha256_trajectories_csv"][0]
        assert "preview" in md and md["duration_s"].value > 50
        checks = result.get_asset_check_evaluations()
        assert len(checks) == 2 and all(c.passed for c in checks)
        # Re-running replaces the partition, never duplicates it.
        assert _materialize(instance, home, "drop_a").success
        assert pl.read_parquet(home.lake_partition("raw_trajectories", "drop_a")).height == traj.height


def test_a_bad_drop_fails_with_its_error_and_writes_nothing(home, small_drop):
    bad = copy_drop(small_drop, home.landing, "bad", max_rows=100)
    lines = (bad / citysim.TRAJECTORIES_FILE).read_text().splitlines()
    header = lines[0].split(",")
    cells = lines[50].split(",")
    cells[header.index("speed")] = "-3"
    lines[50] = ",".join(cells)
    (bad / citysim.TRAJECTORIES_FILE).write_text("\n".join(lines) + "\n")
    with dg.instance_for_test() as instance:
        instance.add_dynamic_partitions(drops_partitions.name, ["bad"])
        result = _materialize(instance, home, "bad")
        assert not result.success
        (failure,) = result.get_step_failure_events()
        message = failure.step_failure_data.user_failure_data.description
        assert "trajectories.csv" in message and "'speed'" in message and "line 51" in message
        assert not home.lake.exists() or not any(p.is_file() for p in home.lake.rglob("*"))


def test_sensor_does_not_rerun_a_drop_the_main_job_already_ingested(home, small_drop):
    copy_drop(small_drop, home.landing, "drop_a", max_rows=200)
    with dg.instance_for_test() as instance:
        instance.add_dynamic_partitions(drops_partitions.name, ["drop_a"])
        assert _materialize(instance, home, "drop_a").success
        result, _ = _evaluate(instance, home)
        assert result.run_requests == [] and list(json.loads(result.cursor)) == ["drop_a"]


# --- issue #11 -------------------------------------------------------------------------------------

def _skip_text(result) -> str:
    if isinstance(result, dg.SkipReason):
        return result.skip_message
    assert result.skip_reason is not None and not result.run_requests
    return result.skip_reason.skip_message


@pytest.mark.parametrize("name", ["my drop", "caf\u00e9", "a,b[1]"])
def test_the_sensor_refuses_the_folder_names_the_cli_refuses_and_says_why(home, small_drop, name):
    copy_drop(small_drop, home.landing, name, max_rows=50)
    copy_drop(small_drop, home.landing, "fine", max_rows=50)
    with dg.instance_for_test() as instance:
        result, _ = _evaluate(instance, home)
        assert [r.partition_key for r in result.run_requests] == ["fine"]
        instance.add_dynamic_partitions(drops_partitions.name, ["fine"])
        again, _ = _evaluate(instance, home, cursor=result.cursor)
        why = _skip_text(again)
    cli = CliRunner().invoke(cli_main, ["validate", str(home.landing / name)])
    assert cli.exit_code == 1
    # The same message on both routes: the folder, and why its name is not a drop id.
    refusal = cli.output.strip().removeprefix("invalid drop: ")
    assert refusal in why and "is not a drop id" in why and "ASCII letters" in why


def _replace_trajectories(drop_dir, rows: int) -> str:
    """Another valid trajectories.csv under the same drop id: its first `rows` rows."""
    path = drop_dir / citysim.TRAJECTORIES_FILE
    lines = path.read_text().splitlines()
    path.write_text("\n".join(lines[: rows + 1]) + "\n")
    return file_sha256(path)


def test_a_changed_drop_is_refused_by_the_asset_and_the_sensor_until_replaced_on_purpose(home, small_drop):
    drop_dir = copy_drop(small_drop, home.landing, "drop_a", max_rows=300)
    with dg.instance_for_test() as instance:
        instance.add_dynamic_partitions(drops_partitions.name, ["drop_a"])
        assert _materialize(instance, home, "drop_a").success
        old = lake_hashes(home, "drop_a")["trajectories_csv"]
        lake_before = home.lake_partition("raw_trajectories", "drop_a").read_bytes()
        version = instance.get_latest_materialization_event(dg.AssetKey("raw_trajectories")).tags
        new = _replace_trajectories(drop_dir, 200)
        # The sensor, on its next tick: the drop, the file, both hashes, what to do.
        result, _ = _evaluate(instance, home, cursor=json.dumps(["drop_a"]))
        why = _skip_text(result)
        assert "'drop_a' changed after it was ingested" in why and citysim.TRAJECTORIES_FILE in why
        assert old in why and new in why and "ilsg replace-drop drop_a" in why
        # Materializing it again (the UI, --force) is refused too; the lake keeps the old data.
        again = _materialize(instance, home, "drop_a")
        assert not again.success
        (failure,) = again.get_step_failure_events()
        message = failure.step_failure_data.user_failure_data.description
        assert old in message and new in message
        assert home.lake_partition("raw_trajectories", "drop_a").read_bytes() == lake_before
        assert "drop_a" in instance.get_dynamic_partitions(drops_partitions.name)  # kept: its data is valid
        # Replaced on purpose (what `ilsg replace-drop` runs): the new data and hashes in the lake.
        replaced = dg.materialize([raw_drop, raw_trajectories_schema, raw_signal_timing_schema],
                                  partition_key="drop_a", instance=instance,
                                  resources={"ilsg": IlsgResource(home=str(home.home))},
                                  run_config={"ops": {"raw_drop": {"config": {"replace": True}}}})
        assert replaced.success
        assert lake_hashes(home, "drop_a")["trajectories_csv"] == new
        # New files, new data version: what was built from the old data shows as stale in the UI.
        now = instance.get_latest_materialization_event(dg.AssetKey("raw_trajectories")).tags
        assert now["dagster/data_version"] != version["dagster/data_version"]
        assert pl.read_parquet(home.lake_partition("raw_trajectories", "drop_a")).height == 200
        result, _ = _evaluate(instance, home, cursor=json.dumps(["drop_a"]))
        assert "changed" not in _skip_text(result)


def test_a_bad_drop_is_set_aside_and_requested_again_once_fixed(home, small_drop):
    bad = copy_drop(small_drop, home.landing, "bad", max_rows=100)
    good_traj = (bad / citysim.TRAJECTORIES_FILE).read_bytes()
    (bad / citysim.TRAJECTORIES_FILE).write_bytes(gzip.compress(good_traj))
    with dg.instance_for_test() as instance:
        result, _ = _evaluate(instance, home)
        assert [r.run_key for r in result.run_requests] == ["drop:bad"]
        instance.add_dynamic_partitions(drops_partitions.name, ["bad"])
        run = _materialize(instance, home, "bad")
        assert not run.success
        (failure,) = run.get_step_failure_events()
        assert "gzip-compressed" in failure.step_failure_data.user_failure_data.description
        # Set aside: no partition left to hold up the chain over all drops; not requested again as it is.
        assert "bad" not in instance.get_dynamic_partitions(drops_partitions.name)
        assert not home.lake.exists() or not any(p.is_file() for p in home.lake.rglob("*"))
        still, _ = _evaluate(instance, home, cursor=result.cursor)
        assert isinstance(still, (dg.SkipReason, dg.SensorResult)) and not getattr(still, "run_requests", None)
        # Fixed: requested again, under a new run key.
        (bad / citysim.TRAJECTORIES_FILE).write_bytes(good_traj)
        fixed, _ = _evaluate(instance, home, cursor=result.cursor)
        (request,) = fixed.run_requests
        assert request.partition_key == "bad" and request.run_key.startswith("drop:bad:")


def test_the_sensor_waits_while_another_process_writes_to_the_data_root(home, small_drop):
    copy_drop(small_drop, home.landing, "drop_a", max_rows=50)
    with hold_lock_elsewhere(home, "ilsg run") as pid, dg.instance_for_test() as instance:
        result, _ = _evaluate(instance, home)
        text = _skip_text(result)
        assert "busy" in text and f"pid {pid}" in text and "ilsg run" in text
    with dg.instance_for_test() as instance:
        result, _ = _evaluate(instance, home)
        assert [r.partition_key for r in result.run_requests] == ["drop_a"]


def test_the_ui_marks_a_drop_unsynced_when_the_ingest_code_changes(home, small_drop):
    """The materialization records the asset's code version; the staleness Dagster's UI shows
    compares it with the definitions' (here: the same asset with another code version)."""
    from dagster._core.definitions.data_version import CachingStaleStatusResolver, StaleStatus
    from dagster._core.loader import LoadingContextForTest

    from ilsg_assets.defs.ingest.assets import CODE_VERSION

    copy_drop(small_drop, home.landing, "drop_a", max_rows=200)
    key = dg.AssetKey("raw_trajectories")
    with dg.instance_for_test() as instance:
        instance.add_dynamic_partitions(drops_partitions.name, ["drop_a"])
        assert _materialize(instance, home, "drop_a").success
        mat = instance.get_latest_materialization_event(key).asset_materialization
        assert mat.tags["dagster/code_version"] == CODE_VERSION
        # The drop's files name its data: ingesting them again changes nothing downstream would see.
        assert _materialize(instance, home, "drop_a").success
        again = instance.get_latest_materialization_event(key).asset_materialization
        assert again.tags["dagster/data_version"] == mat.tags["dagster/data_version"]
        assert again.tags["dagster/data_version"] != CODE_VERSION

        def status(assets_def):
            graph = dg.Definitions(assets=[assets_def],
                                   resources={"ilsg": IlsgResource(home=str(home.home))}).resolve_asset_graph()
            return CachingStaleStatusResolver(instance, graph, LoadingContextForTest(instance)).get_status(key, "drop_a")

        assert status(raw_drop) == StaleStatus.FRESH
        changed = raw_drop.map_asset_specs(lambda spec: spec.replace_attributes(code_version="0" * 16))
        assert status(changed) == StaleStatus.STALE
