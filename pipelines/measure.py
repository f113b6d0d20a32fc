"""What the benchmarks measure besides time: the process's peak memory."""

from __future__ import annotations

import resource


def peak_rss_mb() -> float:
    """The largest resident set this process has had, in MB (Linux reports KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
