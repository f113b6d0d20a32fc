"""Tuning spread over workers on one study (pipelines/learning/workers.py): `ilsg tune --workers 2`
on a real PostgreSQL database and on a journal file, and two tuners of two data roots ("two
machines") on one PostgreSQL study. The real tuner runs: CRR trained on a real dataset, each trial
scored in SUMO (smoke sizes)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import optuna
from click.testing import CliRunner

from ilsg_cli.main import cli
from pipelines.learning.studies import POSTGRES_ENV, WORKER_ATTR, StudyStore
from pipelines.paths import DataRoot
from tests.services.postgres import query

FINISHED = ("COMPLETE", "PRUNED")


def _home(tmp_path: Path, name: str, dataset) -> Path:
    from pipelines.drops.dataset import write_dataset

    home = tmp_path / name
    write_dataset(DataRoot(home), dataset)
    return home


def _json(output: str) -> dict:
    return json.loads(output[output.index('{\n  "'):])


def _trials(url: str, study: str) -> list[tuple[int, str, dict]]:
    """(number, state, owner) of every trial of `study`, read from the database itself."""
    rows = query(url, "SELECT t.number, t.state, a.value_json FROM optuna.trials t "
                      "JOIN optuna.studies s USING (study_id) "
                      "LEFT JOIN optuna.trial_system_attributes a ON a.trial_id = t.trial_id AND a.key = %s "
                      "WHERE s.study_name = %s ORDER BY t.number", (WORKER_ATTR, study))
    return [(n, state, json.loads(owner) if owner else None) for n, state, owner in rows]


def test_two_workers_share_one_postgresql_study_and_finish_exactly_its_trials(small_dataset, tmp_path, pg_url,
                                                                              monkeypatch):
    home = _home(tmp_path, "home", small_dataset)
    monkeypatch.setenv(POSTGRES_ENV, pg_url)
    res = CliRunner().invoke(cli, ["--home", str(home), "--profile", "smoke", "tune", "--study", "w",
                                   "--trials", "4", "--workers", "2"])
    assert res.exit_code == 0, res.output
    assert "Optuna studies in PostgreSQL" in res.output
    out = _json(res.output)
    trials = _trials(pg_url, "w")
    # Exactly the trials asked for, each once, numbered without a gap, none failed or left running.
    assert [n for n, _, _ in trials] == [0, 1, 2, 3]
    assert all(state in FINISHED for _, state, _ in trials), trials
    # Split between two worker processes (neither is this one), each trial run by one of them.
    owners = {(o["host"], o["pid"]) for _, _, o in trials}
    assert len(owners) == 2 and os.getpid() not in {pid for _, pid in owners}
    assert sorted(n for ns in out["workers"].values() for n in ns) == [0, 1, 2, 3] and len(out["workers"]) == 2
    # Each worker seeds its sampler with its first trial's number: no worker repeats another's draws.
    study = optuna.load_study(study_name="w", storage=StudyStore(DataRoot(home), url=pg_url).storage("w"))
    assert len({tuple(sorted(t.params.items())) for t in study.trials}) == 4, [t.params for t in study.trials]
    assert len({t.user_attrs["sampler_seed"] for t in study.trials}) == 2
    assert out["trials"] == 4 and out["storage"].startswith("postgresql+psycopg2://") and "@127.0.0.1" in out["storage"]
    assert not (home / "optuna").exists()  # no journal anywhere


def test_two_workers_share_a_journal_file_on_one_machine(small_dataset, tmp_path):
    home = _home(tmp_path, "home", small_dataset)
    res = CliRunner().invoke(cli, ["--home", str(home), "--profile", "smoke", "tune", "--study", "j",
                                   "--trials", "4", "--workers", "2"])
    assert res.exit_code == 0, res.output
    store = StudyStore(DataRoot(home), url=None)
    study = optuna.load_study(study_name="j", storage=store.storage("j"))
    finished = [t for t in study.trials if t.state.name in FINISHED]
    assert len(finished) == 4 and (home / "optuna" / "j.journal").exists()
    assert len({t.system_attrs[WORKER_ATTR]["pid"] for t in finished}) == 2
    assert len({tuple(sorted(t.params.items())) for t in finished}) == 4
    # Never more than asked: a trial asked once the study was full was given up, never run.
    assert all(t.state.name in (*FINISHED, "FAIL") and not (t.state.name == "FAIL" and t.intermediate_values)
               for t in study.trials)


def test_tuners_of_two_machines_on_one_postgresql_study_never_exceed_its_trials(small_dataset, tmp_path, pg_url):
    """Two data roots (two machines: each its own writer lock) run `ilsg tune --study NAME` at once
    against one database: together they finish exactly the trials asked for."""
    env = {**os.environ, POSTGRES_ENV: pg_url}
    exe = Path(sys.executable).with_name("ilsg")
    procs = [subprocess.Popen([str(exe), "--home", str(_home(tmp_path, f"machine{i}", small_dataset)), "--profile", "smoke",
                               "tune", "--study", "shared", "--trials", "3"], env=env, stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, text=True) for i in range(2)]
    outputs = [p.communicate(timeout=600)[0] for p in procs]
    for i, (p, out) in enumerate(zip(procs, outputs)):
        if p.returncode:  # whole, in the captured stdout: pytest cuts an assertion's message short
            print(f"--- tuner {i} exited {p.returncode}:\n{out}")
    assert [p.returncode for p in procs] == [0, 0]
    trials = _trials(pg_url, "shared")
    assert sum(state in FINISHED for _, state, _ in trials) == 3, trials
    assert not [t for t in trials if t[1] == "RUNNING"]


def test_a_tuner_that_finds_the_study_full_mid_generation_runs_the_trials_it_got(small_dataset, tmp_path):
    """Smoke generations are two trials. With one of a study's two trials running in another live
    process (this one), a tuner gets one trial, then the study is full: it runs that trial to the
    end — giving it up would leave the study short of its trials once the other finishes."""
    home = _home(tmp_path, "home", small_dataset)
    store = StudyStore(DataRoot(home), url=None)
    study = optuna.create_study(study_name="mid", storage=store.storage("mid", trials=2), direction="maximize")
    held = study.ask()  # RUNNING, owned by this process, which outlives the tuner
    exe = Path(sys.executable).with_name("ilsg")
    run = subprocess.run([str(exe), "--home", str(home), "--profile", "smoke", "tune", "--study", "mid", "--trials", "2"],
                         env={k: v for k, v in os.environ.items() if k != POSTGRES_ENV}, capture_output=True,
                         text=True, timeout=600)
    assert run.returncode == 0, run.stdout + run.stderr
    trials = optuna.load_study(study_name="mid", storage=store.storage("mid")).trials
    assert [t.state.name for t in trials] == ["RUNNING", trials[1].state.name] and trials[1].state.name in FINISHED
    assert trials[1].system_attrs[WORKER_ATTR]["pid"] != os.getpid()
    study.tell(held, state=optuna.trial.TrialState.FAIL)
