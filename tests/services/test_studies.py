"""The study storages (pipelines/learning/studies.py) on a real PostgreSQL server and on a journal
file: a running trial belongs to its live process, a study admits no more than its trials, and with
`ILSG_POSTGRES_URL` every study is an RDB study in that database (its own schema) and none a journal."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import time

import optuna
import pytest

from pipelines.learning import studies
from pipelines.learning.studies import WORKER_ATTR, StudyFull, StudyStore
from pipelines.paths import DataRoot
from tests.services.postgres import query

RUNNING, FAIL = optuna.trial.TrialState.RUNNING, optuna.trial.TrialState.FAIL

#: Another process that asks for one trial of study `s` and keeps it running until killed.
HOLDER = textwrap.dedent("""
    import sys, time, optuna
    from pipelines.learning.studies import StudyStore
    from pipelines.paths import DataRoot
    store = StudyStore(DataRoot.resolve(sys.argv[1]), url=sys.argv[2] or None)
    study = optuna.load_study(study_name="s", storage=store.storage("s"))
    print(study.ask().number, flush=True)
    time.sleep(600)
""")

#: Like HOLDER, but it finishes its trial (value 1.0) when a line comes on its stdin, and says so.
FINISHER = HOLDER.replace("time.sleep(600)", "sys.stdin.readline()\nstudy.tell(0, 1.0)\nprint('done', flush=True)\n"
                                              "time.sleep(600)")


@pytest.fixture(params=["journal", "postgresql"])
def store(request, tmp_path) -> StudyStore:
    url = request.getfixturevalue("pg_url") if request.param == "postgresql" else None
    return StudyStore(DataRoot(tmp_path / "home"), url=url)


def _hold_a_trial(store: StudyStore, code: str = HOLDER) -> tuple[subprocess.Popen, int]:
    proc = subprocess.Popen([sys.executable, "-c", code, str(store.root.home), store.url or ""],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    return proc, int(proc.stdout.readline())


def test_a_live_workers_trial_is_never_closed_by_another_tuner_and_holds_its_place(store):
    study = optuna.create_study(study_name="s", storage=store.storage("s", trials=2))
    study.tell(study.ask(), 1.0)
    proc, number = _hold_a_trial(store)
    try:
        # What a tuner does first with the trials a killed tuner left RUNNING: here its owner lives.
        study.tell(number, state=FAIL)
        assert study.trials[number].state == RUNNING
        owner = study.trials[number].system_attrs[WORKER_ATTR]
        assert owner["pid"] == proc.pid
        # One finished and one running trial: a 2-trial study has no room for a third.
        with pytest.raises(StudyFull, match="2 of its 2"):
            study.ask()
    finally:
        proc.kill()
        proc.wait()
    # Its process is gone: now it is an orphan, closed, and its place is free again.
    study.tell(number, state=FAIL)
    assert study.trials[number].state == FAIL
    study.tell(study.ask(), 2.0)
    assert [t.state.name for t in study.trials] == ["COMPLETE", "FAIL", "COMPLETE"]
    with pytest.raises(StudyFull):
        study.ask()


def test_a_trial_its_process_finishes_while_a_tuner_closes_orphans_stays_finished(store):
    """The race of two tuners starting on one study (CI, 2a2010e): a tuner reads the trials left
    RUNNING, and another tuner finishes one of them before it is told FAIL. Neither the tell (which
    reads the trial again) nor the storage (which reads it again under its lock) may then fail it
    or raise."""
    from models.tuning import close_orphans

    study = optuna.create_study(study_name="s", storage=store.storage("s", trials=2))
    proc, number = _hold_a_trial(store, FINISHER)
    try:
        running = study.get_trials(deepcopy=False, states=(RUNNING,))
        trial_id = running[0]._trial_id
        proc.stdin.write("finish\n")
        proc.stdin.flush()
        assert proc.stdout.readline().strip() == "done"
        close_orphans(study, running)  # what it read is stale: the trial is COMPLETE now
        # The window after the tell's own read: the storage, under its claim lock, sees it finished.
        assert study._storage.set_trial_state_values(trial_id, FAIL) is False
        assert [(t.number, t.state.name, t.value) for t in study.trials] == [(number, "COMPLETE", 1.0)]
    finally:
        proc.kill()
        proc.wait()


def test_a_study_of_the_store_is_where_the_store_says(store):
    optuna.create_study(study_name="where", storage=store.storage("where")).optimize(
        lambda t: t.suggest_float("x", 0, 1), n_trials=1)
    assert store.exists("where") and not store.exists("elsewhere")
    if store.kind == "journal":
        assert store.location("where") == str(store.root.optuna / "where.journal")
        assert (store.root.optuna / "where.journal").exists()
    else:
        assert "@127.0.0.1" in store.location("where") and not (store.root.optuna).exists()
        # Optuna's tables in their own schema of the same database, the study and its trial in them.
        assert query(store.url, "SELECT study_name FROM optuna.studies") == [("where",)]
        assert query(store.url, "SELECT number, state FROM optuna.trials") == [(0, "COMPLETE")]


def test_postgres_url_from_the_environment_makes_every_study_an_rdb_study(pg_url, tmp_path, monkeypatch):
    monkeypatch.setenv(studies.POSTGRES_ENV, pg_url)
    store = StudyStore(DataRoot(tmp_path))
    assert store.kind == "postgresql" and isinstance(store.storage("a"), studies.SharedRDB)
    monkeypatch.delenv(studies.POSTGRES_ENV)
    assert StudyStore(DataRoot(tmp_path)).kind == "journal"


def _no_beat_after_the_first(monkeypatch) -> None:
    """The trial's first heartbeat only: a beat of the storage's thread landing after the test has
    aged the heartbeat would make the trial look alive again (on a slow machine, past HEARTBEAT_S)."""
    monkeypatch.setattr(studies, "HEARTBEAT_S", 3600)


def test_a_postgresql_trial_of_another_machine_is_an_orphan_once_its_heartbeat_stops(pg_url, tmp_path, monkeypatch):
    """Across machines only the heartbeat tells: the storage beats for its own trials (a tuner that
    asks and tells sends none of Optuna's own), and another machine's silent trial is closed."""
    _no_beat_after_the_first(monkeypatch)
    store = StudyStore(DataRoot(tmp_path), url=pg_url)
    storage = store.storage("s")
    study = optuna.create_study(study_name="s", storage=storage)
    trial = study.ask()
    assert query(pg_url, "SELECT count(*) FROM optuna.trial_heartbeats") == [(1,)]
    # Make it another machine's trial whose heartbeat stopped two minutes ago.
    owner = {**study.trials[trial.number].system_attrs[WORKER_ATTR], "host": "another-machine"}
    storage.set_trial_system_attr(trial._trial_id, WORKER_ATTR, owner)
    storage._beating.discard(trial._trial_id)
    other = optuna.load_study(study_name="s", storage=store.storage("s"))
    other.tell(trial.number, state=FAIL)
    assert other.trials[trial.number].state == RUNNING  # its heartbeat is fresh: alive
    query(pg_url, "UPDATE optuna.trial_heartbeats SET heartbeat = heartbeat - interval '2 minutes' "
                  "RETURNING trial_id")
    other.tell(trial.number, state=FAIL)
    assert other.trials[trial.number].state == FAIL


def test_a_tuner_retries_once_the_trial_of_a_machine_whose_heartbeat_stopped(pg_url, tmp_path, monkeypatch):
    """What `Study.optimize` would do with a stale trial, done by a tuner that asks and tells: the
    trial is failed and queued once more with the same settings, which the next ask runs."""
    from models.tuning import close_orphans, search_space

    _no_beat_after_the_first(monkeypatch)
    store = StudyStore(DataRoot(tmp_path), url=pg_url)
    storage = store.storage("s", trials=3)
    study = optuna.create_study(study_name="s", storage=storage, direction="maximize")
    trial = study.ask()
    params = search_space(trial)
    trial.set_user_attr("epoch9", [{"return": 1.0}])  # what the dead run had got to: its rung
    storage.set_trial_system_attr(trial._trial_id, "completed_rung_0", 1.0)
    owner = {**study.trials[trial.number].system_attrs[WORKER_ATTR], "host": "another-machine"}
    storage.set_trial_system_attr(trial._trial_id, WORKER_ATTR, owner)
    storage._beating.discard(trial._trial_id)
    other = optuna.load_study(study_name="s", storage=store.storage("s", trials=3))
    close_orphans(other)
    assert [t.state.name for t in other.trials] == ["RUNNING"]  # its heartbeat is fresh: alive
    query(pg_url, "UPDATE optuna.trial_heartbeats SET heartbeat = heartbeat - interval '2 minutes' "
                  "RETURNING trial_id")
    close_orphans(other)
    assert [t.state.name for t in other.trials] == ["FAIL", "WAITING"]
    # A fresh run of the same settings: not the dead run's rungs (the pruner would skip them), owner or results.
    waiting = other.trials[1]
    assert waiting.system_attrs == {"failed_trial": 0, "retry_history": [0]} and waiting.user_attrs == {}
    retry = other.ask()
    assert retry.number == 1 and search_space(retry) == params
    assert other.trials[1].system_attrs[WORKER_ATTR]["pid"] == os.getpid()  # this tuner runs it now
    other.tell(retry, 1.0)
    assert [t.state.name for t in other.trials] == ["FAIL", "COMPLETE"]


def test_the_storage_beats_for_its_running_trials_until_they_end(pg_url, tmp_path, monkeypatch):
    monkeypatch.setattr(studies, "HEARTBEAT_S", 1)
    store = StudyStore(DataRoot(tmp_path), url=pg_url)
    study = optuna.create_study(study_name="s", storage=store.storage("s"))
    trial = study.ask()

    def beat():
        return query(pg_url, "SELECT heartbeat FROM optuna.trial_heartbeats")[0][0]

    first = beat()
    time.sleep(2.5)
    assert beat() > first
    study.tell(trial, 1.0)
    time.sleep(1.5)
    last = beat()
    time.sleep(1.5)
    assert beat() == last


def test_a_running_tuner_retries_a_trial_whose_machine_died_mid_study(pg_url, tmp_path, monkeypatch):
    """Another machine's tuner dies while this one runs its first generation: before its next
    generation this tuner closes the dead trial and runs its retry (the same settings), instead of
    leaving it RUNNING and filling its place with new ones."""
    from models.crr import CRRConfig
    from models.tuning import TuningConfig, tune
    from tests.models.test_algorithms import bandit
    from tests.models.test_tuning import bandit_return

    _no_beat_after_the_first(monkeypatch)
    store = StudyStore(DataRoot(tmp_path), url=pg_url)
    cfg = TuningConfig(trials=3, seeds=1, epochs=1, steps_per_epoch=2, generation=1)
    dead = {}

    def evaluate_while_a_machine_dies(model):
        if not dead:  # a tuner elsewhere takes a trial, then its machine goes silent
            storage = store.storage("mid", trials=3)
            elsewhere = optuna.load_study(study_name="mid", storage=storage)
            trial = elsewhere.ask({"actor_lr": optuna.distributions.FloatDistribution(1e-5, 1e-3, log=True)})
            owner = {**elsewhere.trials[trial.number].system_attrs[WORKER_ATTR], "host": "another-machine"}
            storage.set_trial_system_attr(trial._trial_id, WORKER_ATTR, owner)
            storage._beating.discard(trial._trial_id)
            query(pg_url, "UPDATE optuna.trial_heartbeats SET heartbeat = heartbeat - interval '2 minutes' "
                          "WHERE trial_id = %s RETURNING trial_id", (trial._trial_id,))
            dead.update(number=trial.number, actor_lr=trial.params["actor_lr"])
        return bandit_return(model)

    study = tune(bandit(n=300, terminal_share=0.5), cfg, store.storage("mid", trials=3), "mid",
                 evaluate_while_a_machine_dies, DataRoot(tmp_path), base=CRRConfig(hidden=(16,)))
    states = [t.state.name for t in study.trials]
    assert states[dead["number"]] == "FAIL" and "RUNNING" not in states and "WAITING" not in states
    (retry,) = [t for t in study.trials if t.system_attrs.get("failed_trial") == dead["number"]]
    assert retry.state.name in ("COMPLETE", "PRUNED") and retry.params["actor_lr"] == dead["actor_lr"]
    assert sum(s in ("COMPLETE", "PRUNED") for s in states) == 3
