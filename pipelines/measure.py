"""What the benchmarks measure besides time: the process's peak memory."""

from __future__ import annotations

import resource


def peak_rss_mb() -> float:
    """The largest resident set this process's own memory has had, in MB: `VmHWM` of
    /proc/self/status, which an exec starts afresh. Not getrusage's `ru_maxrss`: Linux carries the
    parent's resident set at the fork into it, so a benchmark side started from a 1 GB parent read
    1 GB however little it used (tests/test_measure.py)."""
    try:
        with open("/proc/self/status") as f:
            return next(int(line.split()[1]) for line in f if line.startswith("VmHWM:")) / 1024.0
    except (OSError, StopIteration):  # not Linux: the nearest figure there is
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
