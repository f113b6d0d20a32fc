"""One `ilsg ui` (dagster dev on a fresh data root with one drop, smoke profile) for the UI tests of
this folder: the GraphQL test and the browser test share it, and what automation runs meanwhile."""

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

from tests.conftest import copy_drop

#: The drop the UI server's data root holds.
UI_DROP = "ui_drop"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="session")
def ui_server(tmp_path_factory, small_drop):
    """(port, data root) of a running `ilsg ui`; the landing sensor ingests the drop and declarative
    automation brings the chain up to date meanwhile."""
    home = tmp_path_factory.mktemp("ui") / "home"
    copy_drop(small_drop, home / "landing", UI_DROP)  # whole: the chain must reach E1
    port = _free_port()
    env = {k: v for k, v in os.environ.items() if k not in ("DAGSTER_HOME", "ILSG_POSTGRES_URL")}
    env["ILSG_HOME"] = str(home)
    env["ILSG_PROFILE"] = "smoke"
    exe = Path(sys.executable).with_name("ilsg")
    log = open(home.parent / "dagster-dev.log", "w")
    proc = subprocess.Popen([str(exe), "ui", "--port", str(port)], env=env, start_new_session=True,
                            stdout=log, stderr=subprocess.STDOUT)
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
        log.close()
