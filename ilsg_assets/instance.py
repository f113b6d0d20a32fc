"""The Dagster instance lives under the data root: `$ILSG_HOME/dagster`, configured by the repo's
dagster.yaml — or, with `ILSG_POSTGRES_URL` set, by dagster-postgres.yaml, whose run, event-log and
schedule storage are that PostgreSQL database (the folder then holds only the settings and compute logs)."""

import os
import shutil
import socket
from pathlib import Path

import dagster as dg

from pipelines.learning.studies import POSTGRES_ENV, StudyStore, postgres_url, without_password
from pipelines.paths import REPO_ROOT, DataRoot

#: The instance settings of each storage, at the root of the repository.
SQLITE_YAML, POSTGRES_YAML = "dagster.yaml", "dagster-postgres.yaml"


def instance_yaml() -> Path:
    """The settings the instance gets: dagster-postgres.yaml when `ILSG_POSTGRES_URL` is set."""
    return REPO_ROOT / (POSTGRES_YAML if postgres_url() else SQLITE_YAML)


def describe_storage(root: DataRoot) -> str:
    """Where this data root's runs, events and studies are, in one line (what `ilsg` prints)."""
    url = postgres_url()
    dagster = (f"Dagster runs and events in PostgreSQL ({without_password(url)})" if url
               else f"Dagster runs and events in SQLite under {root.dagster}")
    return f"storage: {dagster}; {StudyStore(root).describe()}"


def prepare_dagster_home(root: DataRoot) -> Path:
    """Create `$ILSG_HOME/dagster` with the settings of `instance_yaml()` as its dagster.yaml
    (refreshed when they changed, or when the storage did)."""
    home = root.dagster
    home.mkdir(parents=True, exist_ok=True)
    url = postgres_url()
    if url:  # what Dagster (and `dagster dev`'s processes) read through `env:`: with its driver named
        os.environ[POSTGRES_ENV] = url
    source, target = instance_yaml(), home / "dagster.yaml"
    if not target.exists() or target.read_bytes() != source.read_bytes():
        shutil.copyfile(source, target)
    return home


CODE_LOCATION = "ilsg"


def write_workspace(root: DataRoot) -> Path:
    """A workspace file for `dagster dev`: this checkout's definitions as code location `ilsg`."""
    path = prepare_dagster_home(root) / "workspace.yaml"
    path.write_text(
        "# Written by `ilsg ui`; edits are overwritten.\n"
        "load_from:\n"
        "  - python_module:\n"
        "      module_name: ilsg_assets.definitions\n"
        f"      location_name: {CODE_LOCATION}\n"
        f"      working_directory: {REPO_ROOT}\n"
    )
    return path


def instance_for(root: DataRoot) -> dg.DagsterInstance:
    """The persistent instance of this data root (a user's own DAGSTER_HOME wins if set)."""
    if "DAGSTER_HOME" not in os.environ:
        os.environ["DAGSTER_HOME"] = str(prepare_dagster_home(root))
    return dg.DagsterInstance.get()


# ----------------------------------------------------------------------------------- orphaned runs

#: Run tags that name the process running a run in-process (`ilsg run`, `ilsg replace-drop`).
PID_TAG, HOST_TAG = "ilsg/pid", "ilsg/host"
_UNFINISHED = (dg.DagsterRunStatus.STARTING, dg.DagsterRunStatus.STARTED, dg.DagsterRunStatus.CANCELING)


def process_tags() -> dict[str, str]:
    """Tags for a run this process executes in-process: who to ask whether it is still running."""
    return {PID_TAG: str(os.getpid()), HOST_TAG: socket.gethostname()}


def _process_start_s(pid: int) -> float | None:
    """When a process started (seconds since the epoch), or None if there is no such live process."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        boot = next(float(line.split()[1]) for line in Path("/proc/stat").read_text().splitlines()
                    if line.startswith("btime"))
    except (OSError, StopIteration, ValueError):
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return None
        except PermissionError:
            pass
        return 0.0  # alive, start unknown (no /proc)
    fields = stat[stat.rindex(")") + 2:].split()
    if fields[0] in ("Z", "X"):  # a zombie has ended
        return None
    return boot + int(fields[19]) / os.sysconf("SC_CLK_TCK")


def _run_process(instance: dg.DagsterInstance, run: dg.DagsterRun) -> tuple[int, float | None] | None:
    """(pid, when its run started) of the process that runs `run` on this machine, if known: the tag
    `ilsg run` sets, else (runs the default run launcher started on this machine) the pid and time of
    its RUN_START event, which the run worker writes before the run's record says it started."""
    if PID_TAG in run.tags:
        return (int(run.tags[PID_TAG]), None) if run.tags.get(HOST_TAG) == socket.gethostname() else None
    from dagster._core.launcher import DefaultRunLauncher

    if not isinstance(instance.run_launcher, DefaultRunLauncher):
        return None  # elsewhere (a container, another machine): its own launcher watches it
    records = instance.get_records_for_run(run.run_id, of_type=dg.DagsterEventType.RUN_START, limit=1).records
    entry = records[0].event_log_entry if records else None
    if entry is None or entry.dagster_event is None or entry.dagster_event.pid is None:
        return None
    return entry.dagster_event.pid, entry.timestamp


def fail_orphaned_runs(instance: dg.DagsterInstance) -> list[str]:
    """Mark failed (or canceled) every unfinished run whose process is gone; returns their run ids.

    A run killed with `kill -9` (its `ilsg run`, or its run worker) cannot say that it ended, and
    would stay STARTED in the instance forever (and, with `max_concurrent_runs: 1`, hold up the run
    queue). A process that started after the run did is another one that reuses the pid.
    """
    out = []
    for record in instance.get_run_records(dg.RunsFilter(statuses=list(_UNFINISHED))):
        run = record.dagster_run
        found = _run_process(instance, run)
        if found is None:
            continue
        pid, event_s = found
        started = _process_start_s(pid)
        # Between the RUN_START event and the run record's start time there is a moment when only the
        # event knows; the record's creation is earlier than its process and would make it look new.
        run_start = record.start_time or event_s or record.create_timestamp.timestamp()
        if started is not None and started <= run_start + 1.0:
            continue
        # It may have ended on its own since it was listed (then its process exits): what it wrote
        # stands. Its process gone, nothing changes its record any more, so this read is the last word.
        run = instance.get_run_by_id(run.run_id)
        if run is None or run.status not in _UNFINISHED:
            continue
        message = (f"orphaned: its process (pid {pid} on {socket.gethostname()}) is gone (killed?); "
                   "marked as ended by ilsg")
        if run.status == dg.DagsterRunStatus.CANCELING:
            instance.report_run_canceled(run, message=message)
        else:
            instance.report_run_failed(run, message=message)
        out.append(run.run_id)
    return out
