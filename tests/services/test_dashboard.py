"""`ilsg dashboard` serves the studies with optuna-dashboard, from a journal file and from the real
PostgreSQL database, as its HTTP API shows them."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import optuna
import pytest

from pipelines.learning.studies import POSTGRES_ENV, StudyStore
from pipelines.paths import DataRoot


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _get(url: str, deadline_s: float = 60.0) -> dict:
    deadline = time.time() + deadline_s
    while True:
        try:
            with urllib.request.urlopen(url, timeout=2) as r:
                return json.loads(r.read())
        except OSError:
            if time.time() > deadline:
                raise
            time.sleep(0.5)


@pytest.mark.parametrize("kind", ["journal", "postgresql"])
def test_the_dashboard_serves_the_study_from_its_storage(kind, tmp_path, request):
    url = request.getfixturevalue("pg_url") if kind == "postgresql" else None
    home = tmp_path / "home"
    store = StudyStore(DataRoot(home), url=url)
    optuna.create_study(study_name="crr", storage=store.storage("crr")).optimize(
        lambda t: t.suggest_float("x", 0, 1), n_trials=3)
    env = {k: v for k, v in os.environ.items() if k != POSTGRES_ENV}
    env |= {"ILSG_HOME": str(home), **({POSTGRES_ENV: url} if url else {})}
    port = _free_port()
    proc = subprocess.Popen([str(Path(sys.executable).with_name("ilsg")), "dashboard", "--study", "crr",
                             "--port", str(port)], env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, start_new_session=True)
    try:
        studies = _get(f"http://127.0.0.1:{port}/api/studies")["study_summaries"]
        assert [s["study_name"] for s in studies] == ["crr"]
        detail = _get(f"http://127.0.0.1:{port}/api/studies/{studies[0]['study_id']}?after=0")
        assert [t["state"] for t in detail["trials"]] == ["Complete"] * 3
    finally:
        os.killpg(proc.pid, signal.SIGTERM)
        out = proc.communicate(timeout=30)[0]
    assert ("PostgreSQL" if url else "journal files") in out


def test_the_dashboard_says_when_there_is_no_study(tmp_path):
    env = {**{k: v for k, v in os.environ.items() if k != POSTGRES_ENV}, "ILSG_HOME": str(tmp_path)}
    res = subprocess.run([str(Path(sys.executable).with_name("ilsg")), "dashboard", "--study", "none"], env=env,
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 1 and "no study 'none'" in res.stderr and "ilsg tune first" in res.stderr
