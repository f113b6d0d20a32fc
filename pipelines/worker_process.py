"""What every worker process this project spawns does first (SUMO episodes, curve episodes,
training ensembles, tuning workers), so that a worker can always be stopped and never outlives its
parent.

Why SIGTERM is reset: Dagster's `capture_interrupts` (around `execute_in_process`) maps SIGTERM to
SIGINT's handler when it leaves, and a process started in the background (`nohup ilsg run &`,
`make test &`) has SIGINT ignored, so from then on SIGTERM is ignored too, and a spawned child
inherits an ignored signal: `Process.terminate()` and the kernel's parent-death signal would then
leave the worker running (found as a million-step training worker that outlived its failed pool).
"""

from __future__ import annotations

import ctypes
import signal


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
