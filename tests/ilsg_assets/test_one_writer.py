"""One writer per data root (issue #11): the lock, `ilsg run` refusing a second writer, runs launched
by the daemon waiting for it, and runs left behind by a killed process marked failed."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import dagster as dg
import pytest
from click.testing import CliRunner

from ilsg_assets.defs.executor import one_writer_executor
from ilsg_assets.instance import HOST_TAG, PID_TAG, fail_orphaned_runs
from ilsg_cli.main import cli
from pipelines.paths import DataRoot
from pipelines.writer_lock import DataRootBusy, holder, one_writer
from tests.ilsg_assets.writers import hold_lock_elsewhere, start_holder


@pytest.fixture
def root(tmp_path) -> DataRoot:
    return DataRoot(tmp_path / "home")


def test_a_second_writer_is_refused_naming_the_first_and_a_killed_writer_frees_the_root(root):
    proc = start_holder(root, "ilsg run")
    with pytest.raises(DataRootBusy) as info:
        with one_writer(root, "ilsg tune"):
            pass
    text = str(info.value)
    assert "busy" in text and "ilsg run" in text and f"pid {proc.pid}" in text and socket.gethostname() in text
    assert holder(root)["pid"] == proc.pid
    os.kill(proc.pid, signal.SIGKILL)  # kill -9: the kernel releases the lock, nothing stale is left
    proc.wait()
    assert holder(root) is None
    with one_writer(root, "ilsg tune") as me:
        assert me["pid"] == os.getpid() and holder(root)["what"] == "ilsg tune"
    assert holder(root) is None


def test_a_writer_starting_while_someone_asks_who_holds_the_lock_is_not_refused(root, monkeypatch):
    """`holder()` (every landing-sensor tick) tests the lock by taking it for a moment: a writer
    that tries in that moment waits it out (`PROBE_S`) instead of being refused."""
    import fcntl

    from pipelines import writer_lock
    from pipelines.writer_lock import lock_path

    monkeypatch.setattr(writer_lock, "PROBE_S", 10.0)  # the probe below lets go after 0.1 s, however slow the machine

    lock_path(root).parent.mkdir(parents=True, exist_ok=True)
    probe = open(lock_path(root), "a+")  # another open file: flock conflicts even within one process
    fcntl.flock(probe, fcntl.LOCK_EX | fcntl.LOCK_NB)  # the probe, caught in the middle
    release = threading.Timer(0.1, lambda: fcntl.flock(probe, fcntl.LOCK_UN))
    release.start()
    try:
        with one_writer(root, "ilsg run") as me:
            assert me["what"] == "ilsg run" and holder(root)["pid"] == os.getpid()
    finally:
        release.join()
        probe.close()


def test_the_holder_may_take_the_lock_again_and_so_may_its_children(root):
    child = textwrap.dedent("""
        import sys
        from pipelines.paths import DataRoot
        from pipelines.writer_lock import one_writer
        with one_writer(DataRoot.resolve(sys.argv[1]), "a step of the run"):
            print("covered")
    """)
    with one_writer(root, "a run"):
        with one_writer(root, "an asset inside the run"):  # in-process runs inside `ilsg run`
            pass
        out = subprocess.run([sys.executable, "-c", child, str(root.home)], capture_output=True, text=True,
                             timeout=60)
        assert out.returncode == 0 and out.stdout.strip() == "covered", out.stderr
        assert holder(root)["what"] == "a run"
    # Without the parent's token, the same child is refused while another process holds the lock.
    with hold_lock_elsewhere(root, "ilsg run"):
        env = {k: v for k, v in os.environ.items() if k != "ILSG_WRITER_TOKEN"}
        out = subprocess.run([sys.executable, "-c", child, str(root.home)], capture_output=True, text=True,
                             timeout=60, env=env)
        assert out.returncode != 0 and "busy" in out.stderr


def test_ilsg_run_refuses_while_another_process_writes_to_the_data_root(root):
    root.landing.mkdir(parents=True)
    with hold_lock_elsewhere(root, "ilsg run") as pid:
        res = CliRunner().invoke(cli, ["--home", str(root.home), "--profile", "smoke", "run"])
    assert res.exit_code == 1
    assert "busy" in res.output and f"pid {pid}" in res.output and "wait for it to finish" in res.output
    assert not any(root.landing.iterdir()), "nothing was started: not even the synthetic drop"


# --- a run launched by the daemon: the one-writer executor --------------------------------------------

@dg.op
def write_marker(context) -> None:
    # A step (its own process under the multiprocess executor) may write: it runs under its run's lock.
    root = DataRoot.resolve()
    with one_writer(root, "the step"):
        (root.home / "marker").write_text(str(time.time()))


@dg.job(executor_def=one_writer_executor)
def writer_job():
    write_marker()


def test_a_launched_run_waits_for_the_data_root_then_runs(root, tmp_path, monkeypatch):
    monkeypatch.setenv("ILSG_HOME", str(root.home))
    root.home.mkdir(parents=True)
    (tmp_path / "instance").mkdir()
    with dg.instance_for_test(temp_dir=str(tmp_path / "instance")) as instance:
        holder_proc = start_holder(root, "ilsg run")
        outcome = {}
        thread = threading.Thread(target=lambda: outcome.update(
            result=dg.execute_job(dg.reconstructable(writer_job), instance=instance)))
        thread.start()
        deadline = time.time() + 120
        waiting = False
        while time.time() < deadline and not waiting:
            time.sleep(0.5)
            runs = instance.get_runs()
            if runs:
                logs = instance.all_logs(runs[0].run_id)
                waiting = any("waiting for the data root" in (e.message or "") for e in logs)
        assert waiting, "the run did not say that it waits"
        assert not (root.home / "marker").exists()
        released = time.time()
        holder_proc.stdin.write("\n")
        holder_proc.stdin.flush()
        holder_proc.wait(timeout=30)
        thread.join(timeout=180)
        assert outcome["result"].success
        assert float((root.home / "marker").read_text()) >= released


# --- runs left STARTED by a killed process ---------------------------------------------------------------

_SLEEPY_RUN = textwrap.dedent("""
    import os, socket, sys, time
    import dagster as dg

    @dg.op
    def sleep_long():
        open(sys.argv[2], "w").write("started")
        time.sleep(600)

    @dg.job
    def sleepy():
        sleep_long()

    tags = {"ilsg/pid": str(os.getpid()), "ilsg/host": socket.gethostname()} if sys.argv[3] == "tagged" else {}
    with dg.DagsterInstance.from_config(sys.argv[1]) as instance:
        sleepy.execute_in_process(instance=instance, tags=tags)
""")


@pytest.mark.parametrize("how", ["tagged", "run_start_event"])
def test_a_run_whose_process_was_killed_is_marked_failed_on_the_next_start(tmp_path, how):
    home = tmp_path / "dagster"
    home.mkdir()
    (home / "dagster.yaml").write_text((Path(__file__).resolve().parents[2] / "dagster.yaml").read_text())
    marker = tmp_path / "started"
    proc = subprocess.Popen([sys.executable, "-c", _SLEEPY_RUN, str(home), str(marker), how])
    deadline = time.time() + 120
    while not marker.exists() and time.time() < deadline:
        time.sleep(0.2)
    assert marker.exists(), "the run did not start"
    with dg.DagsterInstance.from_config(str(home)) as instance:
        (run,) = instance.get_runs()
        assert run.status == dg.DagsterRunStatus.STARTED
        assert fail_orphaned_runs(instance) == [], "a live run is left alone"
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        assert instance.get_run_by_id(run.run_id).status == dg.DagsterRunStatus.STARTED  # what Dagster would keep
        assert fail_orphaned_runs(instance) == [run.run_id]
        assert instance.get_run_by_id(run.run_id).status == dg.DagsterRunStatus.FAILURE
        assert fail_orphaned_runs(instance) == []
        assert PID_TAG in run.tags or how != "tagged"
        assert HOST_TAG in run.tags or how != "tagged"


#: A tagged run that ends on its own once the file argv[3] exists.
_FINISHING_RUN = _SLEEPY_RUN.replace(
    "time.sleep(600)", "while not os.path.exists(sys.argv[3]):\n            time.sleep(0.05)").replace(
    'if sys.argv[3] == "tagged" else {}', "")


def test_a_run_that_ends_on_its_own_while_the_sweep_looks_keeps_its_success(tmp_path, monkeypatch):
    """The sweep lists the run STARTED; the run then finishes and its process exits before the sweep
    looks for that process (the landing sensor sweeps every 30 s, beside running runs): the run's
    SUCCESS stands, not an 'orphaned' failure."""
    from ilsg_assets import instance as instance_module

    home = tmp_path / "dagster"
    home.mkdir()
    (home / "dagster.yaml").write_text((Path(__file__).resolve().parents[2] / "dagster.yaml").read_text())
    marker, finish = tmp_path / "started", tmp_path / "finish"
    proc = subprocess.Popen([sys.executable, "-c", _FINISHING_RUN, str(home), str(marker), str(finish)])
    deadline = time.time() + 120
    while not marker.exists() and time.time() < deadline:
        time.sleep(0.2)
    assert marker.exists(), "the run did not start"
    looked_up = instance_module._process_start_s

    def run_ends_first(pid: int):
        finish.touch()  # the run ends now, between the sweep's listing and its look at the process
        assert proc.wait(timeout=120) == 0
        return looked_up(pid)

    monkeypatch.setattr(instance_module, "_process_start_s", run_ends_first)
    with dg.DagsterInstance.from_config(str(home)) as instance:
        assert fail_orphaned_runs(instance) == []
        (run,) = instance.get_runs()
        assert run.status == dg.DagsterRunStatus.SUCCESS
