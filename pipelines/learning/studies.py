"""Where Optuna studies live. By default one journal file per study under the data root's `optuna/`
(`optuna/<name>.journal`, which Optuna's journal storage locks for processes on one machine); with
`ILSG_POSTGRES_URL` set, every study is an RDB study in that PostgreSQL database, which any number
of machines can share. Every tuner, the CLI, the assets and the warehouse find a study's storage here.

Both storages keep two rules, so that any number of worker processes can tune one study
(`pipelines.learning.workers`, or `ilsg tune --study NAME` on several machines):

- **a running trial belongs to its process.** Each trial records who runs it (`ilsg:worker`: host,
  pid and the process's start time). Another process may mark it failed only once its owner is gone —
  on the same host when that pid is no longer that process, elsewhere when its heartbeat stopped
  (PostgreSQL: Optuna's heartbeat, every `HEARTBEAT_S`, stale after `GRACE_S`; a stale trial is
  failed and tried again once with the same parameters). A tuner that closes the trials a killed
  tuner left RUNNING therefore never closes the trial a live worker is running.
- **a study never holds more than its trials.** Given `trials`, the storage admits at most that many
  trials that are finished (complete or pruned), waiting, or running in a live process: a new trial
  is claimed under one lock (PostgreSQL: an advisory lock; journal: a lock on the file), and a worker
  that finds the study full gets `StudyFull` instead of a trial. Optuna's own `MaxTrialsCallback`
  counts only after a trial ends, so two workers could both start the last one.
"""

from __future__ import annotations

import contextlib
import copy
import fcntl
import logging
import os
import socket
import threading
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import optuna
from optuna.storages import RDBStorage, RetryHeartbeatStaleTrialCallback
from optuna.storages.journal import JournalFileBackend, JournalFileOpenLock, JournalStorage
from optuna.exceptions import UpdateFinishedTrialError
from optuna.trial import FrozenTrial, TrialState, create_trial

from models.shared_studies import NoTrialLeft
from pipelines.paths import DataRoot

#: The environment variable that puts every study (and the Dagster instance) in PostgreSQL.
POSTGRES_ENV = "ILSG_POSTGRES_URL"
#: Seconds between two heartbeats of a running trial (PostgreSQL), and how long a silent one lives.
HEARTBEAT_S, GRACE_S = 10, 60
#: The PostgreSQL schema of the Optuna tables (Dagster's are in the default one).
OPTUNA_SCHEMA = "optuna"
#: The trial system attribute naming the process that runs it.
WORKER_ATTR = "ilsg:worker"
#: The advisory lock (PostgreSQL) under which trials are claimed, one per database.
_CLAIM_KEY, _SETUP_KEY = 0x1195_0015, 0x1195_0016
#: States that hold a place in a study (a running one only while its process lives).
_HELD = (TrialState.COMPLETE, TrialState.PRUNED, TrialState.WAITING, TrialState.RUNNING)

_log = logging.getLogger(__name__)
#: Databases whose Optuna schema and tables this process has made sure of.
_SCHEMA_READY: set[str] = set()


class StudyFull(NoTrialLeft):
    """The study already holds its trials: nothing left for this worker to run."""


def with_driver(url: str) -> str:
    """A PostgreSQL URL that names no driver (`postgresql://…`) gets psycopg2's, the one dagster-postgres
    is built for: SQLAlchemy 2.1 would pick psycopg 3, under which Dagster's event notifications fail."""
    scheme, sep, rest = url.partition("://")
    return f"postgresql+psycopg2://{rest}" if sep and scheme in ("postgresql", "postgres") else url


def postgres_url() -> str | None:
    """`$ILSG_POSTGRES_URL` (read when asked, never at import) with its driver named, or None: journal files."""
    url = os.environ.get(POSTGRES_ENV) or None
    return with_driver(url) if url else None


def optuna_url(url: str) -> str:
    """The URL Optuna is given: the same database, in its own schema `optuna`. Dagster keeps its
    tables in the database's default schema, and both track their tables with an `alembic_version`
    table of the same name, which one schema cannot hold twice."""
    from sqlalchemy.engine import make_url

    query = {**make_url(url).query, "options": f"-csearch_path={OPTUNA_SCHEMA}"}
    return make_url(url).set(query=query).render_as_string(hide_password=False)


@contextlib.contextmanager
def _setting_up(url: str):
    """Hold the database's set-up lock while the Optuna schema and tables are made: Optuna creates its
    tables without one, and two workers starting on an empty database would both try."""
    import sqlalchemy

    if url in _SCHEMA_READY:
        yield
        return
    engine = sqlalchemy.create_engine(url)
    try:
        with engine.connect() as con:
            con.execute(sqlalchemy.text("SELECT pg_advisory_lock(:k)"), {"k": _SETUP_KEY})
            try:
                con.execute(sqlalchemy.text(f"CREATE SCHEMA IF NOT EXISTS {OPTUNA_SCHEMA}"))
                con.commit()
                yield
                _SCHEMA_READY.add(url)
            finally:
                con.execute(sqlalchemy.text("SELECT pg_advisory_unlock(:k)"), {"k": _SETUP_KEY})
    finally:
        engine.dispose()


def without_password(url: str) -> str:
    """The URL as it may be shown and recorded: no password."""
    from sqlalchemy.engine import make_url

    return make_url(url).set(password=None).render_as_string(hide_password=False)


# ----------------------------------------------------------------------------------- who runs a trial


def _start_ticks(pid: int) -> int | None:
    """When process `pid` started (clock ticks since boot), or None when no such live process."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = stat[stat.rindex(")") + 2:].split()
    return None if fields[0] in ("Z", "X") else int(fields[19])  # a zombie has ended


def this_worker() -> dict:
    """This process as a trial's owner."""
    return {"host": socket.gethostname(), "pid": os.getpid(), "start": _start_ticks(os.getpid())}


def _gone(owner: dict) -> bool | None:
    """Whether the owner process has ended; None when it runs on another host (unknowable here)."""
    if owner.get("host") != socket.gethostname():
        return None
    return _start_ticks(int(owner["pid"])) != owner.get("start")


class _SharedTrials:
    """The two rules of the module docstring, over an Optuna storage (mixed in before it)."""

    trials: int | None = None

    def _claim(self):  # pragma: no cover - each storage has its own lock
        raise NotImplementedError

    def _stale(self, trial: FrozenTrial, owner: dict) -> bool:
        """Whether a trial of another host is abandoned (only a heartbeat can tell)."""
        return False

    def _study_of(self, trial_id: int) -> int | None:
        return None

    def _owned(self, trial_id: int) -> None:
        """This process now runs the trial (a storage with heartbeats starts beating for it)."""

    def _live(self, trial: FrozenTrial) -> bool:
        owner = trial.system_attrs.get(WORKER_ATTR)
        if not owner:
            return False  # not ours: what the tuner's clean-up always took for an orphan
        gone = _gone(owner)
        return not self._stale(trial, owner) if gone is None else not gone

    def _admit(self, study_id: int, template: FrozenTrial | None) -> FrozenTrial | None:
        """Under the claim lock: refuse a trial past the study's `trials`; name this process as the
        owner of a new running trial (in the trial as it is created, so that no one sees it ownerless)."""
        state = TrialState.RUNNING if template is None else template.state
        if state not in (TrialState.RUNNING, TrialState.WAITING):
            return template  # a finished trial added as it is (`Study.add_trial`)
        if self.trials is not None:
            held = [t for t in self.get_all_trials(study_id, deepcopy=False, states=_HELD)
                    if t.state != TrialState.RUNNING or self._live(t)]
            if len(held) >= self.trials:
                raise StudyFull(f"the study holds {len(held)} of its {self.trials} trials "
                                "(finished, waiting or running)")
        if state == TrialState.WAITING:
            return template
        trial = copy.deepcopy(template) if template is not None else create_trial(state=TrialState.RUNNING)
        trial.system_attrs = {**trial.system_attrs, WORKER_ATTR: {**this_worker(), "study": study_id}}
        return trial

    def set_trial_state_values(self, trial_id: int, state: TrialState, values=None) -> bool:
        if state not in (TrialState.FAIL, TrialState.RUNNING):
            return super().set_trial_state_values(trial_id, state, values)
        with self._claim():
            if state == TrialState.RUNNING:  # a waiting trial taken by this process
                taken = super().set_trial_state_values(trial_id, state, values)
                if taken:
                    super().set_trial_system_attr(trial_id, WORKER_ATTR,
                                                  {**this_worker(), "study": self._study_of(trial_id)})
                    self._owned(trial_id)
                return taken
            trial = self.get_trial(trial_id)
            owner = trial.system_attrs.get(WORKER_ATTR) or {}
            mine = {k: owner.get(k) for k in ("host", "pid", "start")} == this_worker()
            if trial.state == TrialState.RUNNING and not mine and self._live(trial):
                _log.warning("trial %s runs in pid %s on %s, which is alive: not marked failed", trial.number,
                             owner.get("pid"), owner.get("host"))
                return False
            try:
                return super().set_trial_state_values(trial_id, state, values)
            except UpdateFinishedTrialError:
                # Its process finished it after the caller read it running (its COMPLETE does not wait
                # for this lock): nothing to close.
                _log.info("trial %s is already finished: not marked failed", trial.number)
                return False


class SharedJournal(_SharedTrials, JournalStorage):
    """A study journal file that processes of one machine share (`JournalFileOpenLock`)."""

    def __init__(self, path: Path, trials: int | None = None):
        path.parent.mkdir(parents=True, exist_ok=True)
        super().__init__(JournalFileBackend(str(path), lock_obj=JournalFileOpenLock(str(path))))
        self.path, self.trials = path, trials

    @contextlib.contextmanager
    def _claim(self):
        # flock on the journal itself: the journal's own lock is another file (`<path>.lock`).
        with open(self.path, "a") as f:
            fcntl.flock(f, fcntl.LOCK_EX)
            try:
                yield
            finally:
                fcntl.flock(f, fcntl.LOCK_UN)

    def create_new_trial(self, study_id: int, template_trial: FrozenTrial | None = None) -> int:
        with self._claim():
            return super().create_new_trial(study_id, self._admit(study_id, template_trial))


class RetryStaleOnce(RetryHeartbeatStaleTrialCallback):
    """Optuna's retry of a stale trial (once), as a fresh run of the same settings: the copy keeps
    only the retry's own record (`failed_trial`, `retry_history`), not the dead run's attributes —
    its pruner rungs (`completed_rung_k`: the copy would skip the checks at those rungs), its owner
    and the tuner's per-epoch results."""

    def __call__(self, study: optuna.Study, trial: FrozenTrial) -> None:
        fresh = copy.copy(trial)
        fresh.system_attrs = {k: v for k, v in trial.system_attrs.items() if k in ("failed_trial", "retry_history")}
        fresh.user_attrs = {}
        super().__call__(study, fresh)


class SharedRDB(_SharedTrials, RDBStorage):
    """An RDB (PostgreSQL) storage whose running trials send heartbeats.

    Optuna sends a trial's heartbeat only inside `Study.optimize`; a tuner that asks and tells its
    trials itself would send none, and a trial of a worker killed on another machine would then
    hold its place for ever. So this storage beats for the trials its own process runs (one daemon
    thread, every `HEARTBEAT_S`, from the trial's creation to its end)."""

    def __init__(self, url: str, trials: int | None = None):
        with warnings.catch_warnings(), _setting_up(url):
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            super().__init__(optuna_url(url), heartbeat_interval=HEARTBEAT_S, grace_period=GRACE_S,
                             heartbeat_stale_trial_callback=RetryStaleOnce(max_retry=1))
        self.trials = trials
        # Optuna warns on every `ask` from a storage with heartbeats outside `optimize`, where its own
        # heartbeat thread does not run; this storage beats itself, so the warning does not apply.
        warnings.filterwarnings("ignore", message="Heartbeat of storage is supposed to be used with Study.optimize")
        self._beating: set[int] = set()
        self._beat_lock = threading.Lock()
        self._beat_thread: threading.Thread | None = None

    def __getstate__(self):
        state = super().__getstate__()
        for k in ("_beat_lock", "_beat_thread"):
            state.pop(k, None)
        return {**state, "_beating": set()}

    def __setstate__(self, state):
        super().__setstate__(state)
        self._beat_lock, self._beat_thread = threading.Lock(), None

    def _beat(self, trial_id: int) -> None:
        """Start beating for a trial this process runs."""
        self.record_heartbeat(trial_id)
        with self._beat_lock:
            self._beating.add(trial_id)
            if self._beat_thread is None or not self._beat_thread.is_alive():
                self._beat_thread = threading.Thread(target=self._beat_loop, name="ilsg-heartbeat", daemon=True)
                self._beat_thread.start()

    def _beat_loop(self) -> None:
        while True:
            time.sleep(HEARTBEAT_S)
            with self._beat_lock:
                trial_ids = list(self._beating)
            for trial_id in trial_ids:
                with contextlib.suppress(Exception):  # a lost connection: the next beat tries again
                    if self.get_trial(trial_id).state.is_finished():  # closed by another tuner
                        with self._beat_lock:
                            self._beating.discard(trial_id)
                        continue
                    self.record_heartbeat(trial_id)

    def _owned(self, trial_id: int) -> None:
        self._beat(trial_id)

    def set_trial_state_values(self, trial_id: int, state: TrialState, values=None) -> bool:
        changed = super().set_trial_state_values(trial_id, state, values)
        if changed and state.is_finished():
            with self._beat_lock:
                self._beating.discard(trial_id)
        return changed

    @contextlib.contextmanager
    def _claim(self):
        import sqlalchemy

        with self.engine.connect() as con:
            con.execute(sqlalchemy.text("SELECT pg_advisory_lock(:k)"), {"k": _CLAIM_KEY})
            try:
                yield
            finally:
                con.execute(sqlalchemy.text("SELECT pg_advisory_unlock(:k)"), {"k": _CLAIM_KEY})

    def _create_new_trial(self, study_id: int, template_trial: FrozenTrial | None = None) -> FrozenTrial:
        # Optuna's cache in front of an RDB storage creates trials through this method.
        with self._claim():
            trial = super()._create_new_trial(study_id, self._admit(study_id, template_trial))
        if trial.state == TrialState.RUNNING:
            self._owned(trial._trial_id)
        return trial

    def _study_of(self, trial_id: int) -> int | None:
        import sqlalchemy

        with self.engine.connect() as con:
            return con.execute(sqlalchemy.text("SELECT study_id FROM trials WHERE trial_id = :t"),
                               {"t": trial_id}).scalar()

    def _stale(self, trial: FrozenTrial, owner: dict) -> bool:
        study = owner.get("study")
        return study is not None and trial._trial_id in self._get_stale_trial_ids(int(study))


def journal(path: Path, trials: int | None = None) -> SharedJournal:
    """A study journal file, locked so that processes of one machine can share it."""
    return SharedJournal(path, trials)


@dataclass(frozen=True)
class StudyStore:
    """The studies of a data root: journal files under `optuna/`, or, with a PostgreSQL URL (by
    default `$ILSG_POSTGRES_URL`), RDB studies in that database."""

    root: DataRoot
    url: str | None = field(default_factory=postgres_url)

    def __post_init__(self):
        if self.url:
            object.__setattr__(self, "url", with_driver(self.url))

    @property
    def kind(self) -> str:
        return "postgresql" if self.url else "journal"

    def describe(self) -> str:
        """One line for the user: where the studies are."""
        if self.url:
            return f"Optuna studies in PostgreSQL ({without_password(self.url)})"
        return f"Optuna studies in journal files ({self.root.optuna}/<study>.journal)"

    def location(self, name: str) -> str:
        """What a card's lineage records and the dashboard is shown: the study's journal file, or the
        database's URL without its password."""
        return without_password(self.url) if self.url else str(self.root.optuna / f"{name}.journal")

    def dashboard_target(self, name: str) -> str:
        """What `optuna-dashboard` is given: the journal file, or the full database URL."""
        if not self.url:
            return self.location(name)
        self.storage(name)  # the schema and tables exist before the dashboard looks
        return optuna_url(self.url)

    def exists(self, name: str) -> bool:
        if self.url:
            return name in optuna.study.get_all_study_names(self.storage(name))
        return Path(self.location(name)).exists()

    def storage(self, name: str, *, trials: int | None = None):
        """The Optuna storage that holds study `name`; with `trials`, one that admits no more than
        that many (finished, waiting or running) trials."""
        return SharedRDB(self.url, trials) if self.url else journal(Path(self.location(name)), trials)
