"""What every worker process this project spawns does first (SUMO episodes, curve episodes,
training ensembles, tuning workers), so that a worker can always be stopped and never outlives its
parent.

Why SIGTERM is reset: Dagster's `capture_interrupts` (around `execute_in_process`) maps SIGTERM to
SIGINT's handler when it leaves, and a process started in the background (`nohup ilsg run &`,
`make test &`) has SIGINT ignored, so from then on SIGTERM is ignored too, and a spawned child
inherits an ignored signal: `Process.terminate()` and the kernel's parent-death signal would then
leave the worker running (found as a million-step training worker that outlived its failed pool).
So each worker resets SIGTERM (`start_worker`), and the main job puts the parent's SIGTERM back
after each Dagster run (`keep_sigterm`); a test or a notebook that calls `materialize` itself still
leaves it ignored, hence both.
"""

from __future__ import annotations

import contextlib
import ctypes
import signal
import threading
from collections.abc import Iterator


def start_worker() -> None:
    """SIGTERM back to its default (ends the process), and the kernel asked to end the worker when
    its parent ends (Linux `PR_SET_PDEATHSIG`) with SIGKILL, which nothing ignores: a worker holds
    nothing its parent's end does not already lose. Until this has run, a worker that inherited an
    ignored SIGTERM ignores it, so whoever stops workers that may still be starting kills them."""
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


@contextlib.contextmanager
def keep_sigterm() -> Iterator[None]:
    """This process's SIGTERM handler as it was before the block, whatever the block (a Dagster run)
    leaves behind; signal handlers live in the main thread only, elsewhere this does nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    before = signal.getsignal(signal.SIGTERM)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, before)
