"""The Dagster instance lives under the data root: `$ILSG_HOME/dagster`, configured by the repo's dagster.yaml."""

import os
import shutil
import socket
from pathlib import Path

import dagster as dg

from pipelines.paths import REPO_ROOT, DataRoot


def prepare_dagster_home(root: DataRoot) -> Path:
    """Create `$ILSG_HOME/dagster` with the repo's dagster.yaml (refreshed when it changed)."""
    home = root.dagster
    home.mkdir(parents=True, exist_ok=True)
    source, target = REPO_ROOT / "dagster.yaml", home / "dagster.yaml"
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


def _run_process(instance: dg.DagsterInstance, run: dg.DagsterRun) -> int | None:
    """The pid of the process that runs `run` on this machine, if known: the tag `ilsg run` sets, else
    (runs the default run launcher started on this machine) the pid of its RUN_START event."""
    if PID_TAG in run.tags:
        return int(run.tags[PID_TAG]) if run.tags.get(HOST_TAG) == socket.gethostname() else None
    from dagster._core.launcher import DefaultRunLauncher

    if not isinstance(instance.run_launcher, DefaultRunLauncher):
        return None  # elsewhere (a container, another machine): its own launcher watches it
    records = instance.get_records_for_run(run.run_id, of_type=dg.DagsterEventType.RUN_START, limit=1).records
    event = records[0].event_log_entry.dagster_event if records else None
    return event.pid if event is not None else None


def fail_orphaned_runs(instance: dg.DagsterInstance) -> list[str]:
    """Mark failed (or canceled) every unfinished run whose process is gone; returns their run ids.

    A run killed with `kill -9` (its `ilsg run`, or its run worker) cannot say that it ended, and
    would stay STARTED in the instance forever (and, with `max_concurrent_runs: 1`, hold up the run
    queue). A process that started after the run did is another one that reuses the pid.
    """
    out = []
    for record in instance.get_run_records(dg.RunsFilter(statuses=list(_UNFINISHED))):
        run = record.dagster_run
        pid = _run_process(instance, run)
        if pid is None:
            continue
        started = _process_start_s(pid)
        run_start = record.start_time or record.create_timestamp.timestamp()
        if started is not None and started <= run_start + 1.0:
            continue
        message = (f"orphaned: its process (pid {pid} on {socket.gethostname()}) is gone (killed?); "
                   "marked as ended by ilsg")
        if run.status == dg.DagsterRunStatus.CANCELING:
            instance.report_run_canceled(run, message=message)
        else:
            instance.report_run_failed(run, message=message)
        out.append(run.run_id)
    return out
