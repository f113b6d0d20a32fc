"""The benchmarks' peak memory (pipelines/measure.py) is the measured process's own, not its parent's."""

from __future__ import annotations

import json
import subprocess
import sys

from pipelines.measure import peak_rss_mb

#: A side that uses little memory, then 200 MB: it reports its own peak each time.
SIDE = """
import json
from pipelines.measure import peak_rss_mb
small = peak_rss_mb()
block = bytearray(200 << 20)
block[::4096] = b"\\x01" * len(block[::4096])  # touch every page
print(json.dumps([small, peak_rss_mb()]))
"""


def test_a_side_started_by_a_large_parent_reports_its_own_peak():
    held = bytearray(600 << 20)
    held[::4096] = b"\x01" * len(held[::4096])
    assert peak_rss_mb() > 600
    out = subprocess.run([sys.executable, "-c", SIDE], capture_output=True, text=True, check=True).stdout
    small, large = json.loads(out.splitlines()[-1])
    # getrusage's ru_maxrss read > 600 MB here: the parent's resident set at the fork.
    assert small < 300, small
    assert 190 < large - small < 260, (small, large)
    del held
