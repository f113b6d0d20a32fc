"""Another process that writes to a data root: it holds the one-writer lock until told (or killed)."""

from __future__ import annotations

import contextlib
import subprocess
import sys
from collections.abc import Iterator

from pipelines.paths import DataRoot

_HOLDER = """
import sys
from pipelines.paths import DataRoot
from pipelines.writer_lock import one_writer
with one_writer(DataRoot.resolve(sys.argv[1]), sys.argv[2]):
    print("holding", flush=True)
    sys.stdin.readline()
"""


def start_holder(root: DataRoot, what: str) -> subprocess.Popen:
    """A process holding `root`'s writer lock (started and holding when this returns)."""
    proc = subprocess.Popen([sys.executable, "-c", _HOLDER, str(root.home), what], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True)
    line = proc.stdout.readline()
    assert line.strip() == "holding", f"the holder did not start: {line!r}"
    return proc


@contextlib.contextmanager
def hold_lock_elsewhere(root: DataRoot, what: str) -> Iterator[int]:
    """Hold `root`'s writer lock in another process for the block; yields its pid."""
    proc = start_holder(root, what)
    try:
        yield proc.pid
    finally:
        with contextlib.suppress(OSError):
            proc.stdin.write("\n")
            proc.stdin.flush()
        proc.wait(timeout=30)
