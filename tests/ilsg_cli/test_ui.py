"""`ilsg ui` serves the graph, and a materialization launched through it (as the UI does) succeeds."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest
from dagster_graphql import DagsterGraphQLClient

from tests.conftest import copy_drop


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def ui_server(tmp_path, small_drop):
    home = tmp_path / "home"
    copy_drop(small_drop, home / "landing", "ui_drop", max_rows=400)
    port = _free_port()
    env = {k: v for k, v in os.environ.items() if k != "DAGSTER_HOME"}
    env["ILSG_HOME"] = str(home)
    env["ILSG_PROFILE"] = "smoke"  # the automation sensor brings the whole chain up to date meanwhile
    exe = Path(sys.executable).with_name("ilsg")
    proc = subprocess.Popen([str(exe), "ui", "--port", str(port)], env=env, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 120
        while time.time() < deadline:
            try:
                if urllib.request.urlopen(f"http://127.0.0.1:{port}/server_info", timeout=2).status == 200:
                    break
            except OSError:
                time.sleep(1)
        else:
            pytest.fail("dagster dev did not come up within 120 s")
        yield port, home
    finally:
        os.killpg(proc.pid, signal.SIGTERM)  # dagster dev ignores SIGINT without a terminal
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)


def test_a_run_launched_through_the_webserver_materializes_the_drop(ui_server):
    port, home = ui_server
    client = DagsterGraphQLClient("127.0.0.1", port_number=port)
    # The sensor (on by default) adds the partition and starts its own run; wait for that first.
    deadline = time.time() + 120
    while not (home / "lake" / "raw_trajectories" / "drop=ui_drop" / "part-0.parquet").exists():
        assert time.time() < deadline, "the landing sensor did not ingest the drop"
        time.sleep(2)
    run_id = client.submit_job_execution("drop_job", repository_location_name="ilsg",
                                         tags={"dagster/partition": "ui_drop"})
    deadline = time.time() + 400  # beside the chain's run that declarative automation starts
    while (status := client.get_run_status(run_id).value) not in ("SUCCESS", "FAILURE", "CANCELED"):
        assert time.time() < deadline, f"run {run_id} still {status}"
        time.sleep(2)
    assert status == "SUCCESS"
