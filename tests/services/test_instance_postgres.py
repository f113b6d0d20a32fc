"""The Dagster instance and the Optuna studies in PostgreSQL when `ILSG_POSTGRES_URL` is set, on a
real server: the instance ilsg prepares uses dagster-postgres for runs, events and schedules, and a
smoke-profile run through the main job leaves its runs and events, and the study's trials, in the
database — none in SQLite under `dagster/` or in a journal — and the warehouse reads the trials there."""

from __future__ import annotations

import dagster as dg
import duckdb
import pytest

from ilsg_assets.defs.ingest.assets import raw_drop
from ilsg_assets.defs.ingest.checks import raw_signal_timing_schema, raw_trajectories_schema
from ilsg_assets.defs.ingest.sensors import drop_job
from ilsg_assets.defs.learning.assets import crr_tuning
from ilsg_assets.defs.mdp.assets import mdp_dataset, mdp_transitions
from ilsg_assets.defs.resources import resources_for
from ilsg_assets.defs.warehouse.assets import warehouse
from ilsg_assets.instance import describe_storage, instance_for, prepare_dagster_home
from ilsg_assets.main_job import ALL_DROPS, run_main_job
from pipelines.learning.studies import POSTGRES_ENV
from pipelines.paths import REPO_ROOT, DataRoot
from pipelines.profiles import get_profile
from tests.conftest import copy_drop
from tests.services.postgres import query


@pytest.fixture
def root(tmp_path, monkeypatch, pg_url) -> DataRoot:
    root = DataRoot(tmp_path / "home")
    root.landing.mkdir(parents=True)
    monkeypatch.setenv("ILSG_HOME", str(root.home))
    monkeypatch.setenv(POSTGRES_ENV, pg_url)
    monkeypatch.delenv("DAGSTER_HOME", raising=False)  # the instance under the data root, as `ilsg run` has it
    return root


def _sqlite_files(root: DataRoot) -> list[str]:
    return sorted(str(p.relative_to(root.home)) for p in root.dagster.rglob("*.db"))


def test_with_the_url_the_instance_is_postgresql_and_without_it_sqlite(root, pg_url, monkeypatch):
    home = prepare_dagster_home(root)
    assert (home / "dagster.yaml").read_bytes() == (REPO_ROOT / "dagster-postgres.yaml").read_bytes()
    instance = instance_for(root)
    assert [type(s).__name__ for s in (instance.run_storage, instance.event_log_storage, instance.schedule_storage)] \
        == ["PostgresRunStorage", "PostgresEventLogStorage", "PostgresScheduleStorage"]
    assert "runs" in {t for (t,) in query(pg_url, "SELECT tablename FROM pg_tables WHERE schemaname = 'public'")}
    assert describe_storage(root).startswith("storage: Dagster runs and events in PostgreSQL (postgresql+psycopg2://ilsg@")
    # Unset: the settings and the storage are the files under the data root, as before.
    monkeypatch.delenv(POSTGRES_ENV)
    prepare_dagster_home(root)
    assert (home / "dagster.yaml").read_bytes() == (REPO_ROOT / "dagster.yaml").read_bytes()
    instance = dg.DagsterInstance.from_config(str(home))
    assert type(instance.run_storage).__name__ == "SqliteRunStorage"
    assert "Optuna studies in journal files" in describe_storage(root)


def test_a_smoke_run_keeps_its_runs_events_and_trials_in_postgresql(root, pg_url, small_drop):
    copy_drop(small_drop, root.landing, "pgdrop")
    # The main job over the graph's head: the drop's partition, the dataset, the study (its asset
    # config spreading it over two workers) and the warehouse, on the smoke profile.
    chain = dg.define_asset_job("chain_job", selection=dg.AssetSelection.assets(mdp_dataset, crr_tuning, warehouse),
                                config={"ops": {"crr_tuning": {"config": {"workers": 2}}}})
    defs = dg.Definitions(assets=[raw_drop, mdp_transitions, mdp_dataset, crr_tuning, warehouse],
                          asset_checks=[raw_trajectories_schema, raw_signal_timing_schema], jobs=[drop_job, chain],
                          resources=resources_for(home=str(root.home), profile="smoke"))
    said: list[str] = []
    result = run_main_job(root, get_profile("smoke"), defs, lambda drop: None, say=said.append)
    assert result.success, (result.failed, said)

    runs = query(pg_url, "SELECT run_id, status FROM runs")
    assert {run_id for run_id, _ in runs} == {result.run_ids["pgdrop"], result.run_ids[ALL_DROPS]}
    assert {status for _, status in runs} == {"SUCCESS"}
    materialized = {key for (key,) in query(pg_url, "SELECT DISTINCT asset_key FROM event_logs "
                                                    "WHERE dagster_event_type = 'ASSET_MATERIALIZATION'")}
    assert materialized == {f'["{k}"]' for k in ("raw_trajectories", "raw_signal_timing", "drop_manifest",
                                                 "mdp_transitions", "mdp_dataset", "crr_tuning", "warehouse")}
    trials = query(pg_url, "SELECT s.study_name, t.state, count(*) FROM optuna.trials t JOIN optuna.studies s "
                           "USING (study_id) GROUP BY 1, 2")
    ((study, state, n),) = [t for t in trials if t[1] != "FAIL"] or [(None, None, 0)]
    assert study.startswith("crr-") and study.endswith("-smoke") and n == get_profile("smoke").tune_trials
    # Nothing of it in the files: no SQLite storage under dagster/, no journal.
    assert _sqlite_files(root) == [] and not root.optuna.exists()
    # The warehouse reads the trials from the database.
    with duckdb.connect(str(root.warehouse), read_only=True) as con:
        rows = con.execute("SELECT study, journal, state FROM tuning_trials").fetchall()
    assert {(s, state) for s, _, state in rows if state != "FAIL"} == {(study, state)}
    assert all(j.startswith("postgresql+psycopg2://ilsg@127.0.0.1") and "password" not in j for _, j, _ in rows)
