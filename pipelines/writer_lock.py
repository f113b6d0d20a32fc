"""One writer per data root: a lock that `ilsg run`, `ilsg replace-drop`, `ilsg tune` and the runs
the Dagster daemon launches take before they write under `$ILSG_HOME`.

The lock is `flock(2)` on `$ILSG_HOME/writer.lock`: the kernel releases it when its process
ends, however it ends (`kill -9` included), so a dead writer never leaves a stale lock behind.
The file also says who holds it (pid, host, what, since when), for the message a second writer
gets. A process that holds the lock may take it again (in-process Dagster runs inside `ilsg
run`), and so may its child processes (the steps of a run that the multiprocess executor
starts): the holder exports a token in `ILSG_WRITER_TOKEN` that its children inherit.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import socket
import time
import uuid
from collections.abc import Callable, Iterator
from datetime import datetime, timezone
from pathlib import Path

from pipelines.paths import DataRoot

LOCK_FILE = "writer.lock"
TOKEN_ENV = "ILSG_WRITER_TOKEN"

#: Seconds a writer keeps trying before it is refused: `holder()` (the landing sensor's every tick,
#: `ilsg status`) tests the lock by taking it for a moment, and a writer starting in that moment
#: must not take the probe for another writer.
PROBE_S = 0.5

#: Locks this process holds: lock file -> [open file, depth, token].
_HELD: dict[Path, list] = {}


class DataRootBusy(RuntimeError):
    """Another process writes to this data root; `holder` says who (pid, host, what, since)."""

    def __init__(self, root: DataRoot, holder: dict | None):
        self.root, self.holder = root, holder or {}
        super().__init__(f"the data root {root.home} is busy: {describe(self.holder)} is writing to it. "
                         "One writer at a time: wait for it to finish, then run again")


def describe(holder: dict) -> str:
    """'ilsg run (pid 123 on host, since 2026-12-20 10:00:00 UTC)' from a holder record."""
    if not holder:
        return "another process"
    what = holder.get("what") or "another process"
    return f"{what} (pid {holder.get('pid', '?')} on {holder.get('host', '?')}, since {holder.get('since', '?')})"


def lock_path(root: DataRoot) -> Path:
    return root.home / LOCK_FILE


def _read_holder(path: Path) -> dict:
    try:
        return json.loads(path.read_text() or "{}")
    except (OSError, ValueError):
        return {}


def _free(path: Path) -> bool:
    """Whether nobody holds the lock now (tried and released at once)."""
    if path in _HELD:
        return False
    try:
        with open(path, "a+") as f:
            try:
                fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                return False
            fcntl.flock(f, fcntl.LOCK_UN)
            return True
    except FileNotFoundError:
        return True


def holder(root: DataRoot) -> dict | None:
    """Who holds the data root's lock (pid, host, what, since), or None when it is free."""
    path = lock_path(root)
    if not path.exists() or _free(path):
        return None
    return _read_holder(path)


def _covered_by_parent(path: Path) -> bool:
    """A child of the holder (a run's step process) writes under its parent's lock."""
    token = os.environ.get(TOKEN_ENV)
    return bool(token) and _read_holder(path).get("token") == token and not _free(path)


@contextlib.contextmanager
def one_writer(root: DataRoot, what: str, *, wait_s: float = 0.0, poll_s: float = 1.0,
               on_wait: Callable[[dict], None] | None = None) -> Iterator[dict]:
    """Hold the data root's writer lock for the block; raise DataRootBusy if another process holds it.

    `wait_s` > 0 waits up to that long (`float("inf")`: until it is free), calling `on_wait(holder)`
    once when it starts waiting. Yields the holder record written to the lock file.
    """
    path = lock_path(root)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path in _HELD:
        _HELD[path][1] += 1
        try:
            yield _read_holder(path)
        finally:
            _HELD[path][1] -= 1
        return
    if _covered_by_parent(path):
        yield _read_holder(path)
        return
    f = open(path, "a+")
    start = time.monotonic()
    deadline, told = start + max(wait_s, PROBE_S), False
    try:
        while True:
            try:
                fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                now = time.monotonic()
                if now >= deadline:
                    raise DataRootBusy(root, _read_holder(path)) from None
                if now - start < PROBE_S:  # perhaps a probe (`holder`): it lets go at once
                    time.sleep(0.01)
                    continue
                if on_wait is not None and not told:
                    on_wait(_read_holder(path))
                    told = True
                time.sleep(min(poll_s, deadline - now))
    except BaseException:
        f.close()
        raise
    token = uuid.uuid4().hex
    record = {"what": what, "pid": os.getpid(), "host": socket.gethostname(), "token": token,
              "since": datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M:%S UTC")}
    # Written in place (a rename would put a new, unlocked file under the name).
    f.seek(0)
    f.truncate()
    f.write(json.dumps(record))
    f.flush()
    previous_token = os.environ.get(TOKEN_ENV)
    os.environ[TOKEN_ENV] = token
    _HELD[path] = [f, 1, token]
    try:
        yield record
    finally:
        del _HELD[path]
        if previous_token is None:
            os.environ.pop(TOKEN_ENV, None)
        else:
            os.environ[TOKEN_ENV] = previous_token
        with contextlib.suppress(OSError):
            f.seek(0)
            f.truncate()
        fcntl.flock(f, fcntl.LOCK_UN)
        f.close()
