"""Peak memory and time of E2's report section at a paper-size row count, from real episodes.

    .venv/bin/python docs/measurements/report_memory.py .ilsg/lake/experiments/e2_mixed_traffic --copies 38

A quick `make run`'s E2 holds 12 episodes of 600 s (2 seeds); the paper profile's holds 75 of
3,600 s. This script copies the quick run's episodes `--copies` times under new seeds and
`eval_id`s (38 copies: 5.0 M steps, about the paper's count) into a temporary experiment folder,
the steps in the order an evaluation writes them (scenario by scenario, `sink_parquet`), then
builds E2's section on it in a fresh process and prints its peak resident memory and time as JSON.
With `PYTHONPATH` at a checkout of an earlier commit it measures that code (the copy is made once,
by this one). README "Evaluation in SUMO" (memory of an evaluation) has its figures.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

TABLES = ("steps", "vehicles", "collisions", "decisions", "episodes")

#: Run in a fresh process, so that its peak is the report's alone.
_MEASURE = """
import json, sys, time
from pathlib import Path
import pipelines
from pipelines.experiments import e2_mixed_traffic
t = time.perf_counter()
e2_mixed_traffic.report(Path(sys.argv[1]), Path(sys.argv[2]) / "e2", Path(sys.argv[2]))
# VmHWM, not ru_maxrss (which keeps the copying parent's peak across fork and exec); read here, not
# through pipelines.measure.peak_rss_mb, so that a checkout from before baa262f is measured alike.
hwm = next(int(l.split()[1]) for l in open("/proc/self/status") if l.startswith("VmHWM"))
print(json.dumps({"code": str(Path(pipelines.__file__).parent.parent), "seconds": round(time.perf_counter() - t, 1),
                  "peak_rss_gb": round(hwm / 2**20, 2)}))
"""


def copy_episodes(src: Path, out: Path, copies: int) -> int:
    """`copies` copies of every episode of `src` into `out` (seed + 100·k, eval_id + 'r<k>'); the steps' rows."""
    import polars as pl

    out.mkdir(parents=True, exist_ok=True)
    shutil.copy(src / "run.json", out / "run.json")
    for table in TABLES:
        lf = pl.scan_parquet(src / f"{table}.parquet")
        copied = pl.concat([lf.with_columns(pl.col("seed") + 100 * k, pl.col("eval_id") + f"r{k}")
                            for k in range(copies)])
        if table == "steps":  # scenario by scenario, as the evaluation's episodes come
            copied = copied.sort("method", "mpr", "volume", "seed", maintain_order=True)
        copied.sink_parquet(out / f"{table}.parquet")
    return pl.scan_parquet(out / "steps.parquet").select(pl.len()).collect().item()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("experiment", type=Path, help="a quick run's lake/experiments/e2_mixed_traffic")
    ap.add_argument("--copies", type=int, default=38)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="ilsg-report-memory-") as tmp:
        exp = Path(tmp) / "e2_mixed_traffic"
        rows = copy_episodes(args.experiment, exp, args.copies)
        # cwd: not this checkout, whose folder `-c` would put before PYTHONPATH
        run = subprocess.run([sys.executable, "-c", _MEASURE, str(exp), str(Path(tmp) / "reports")],
                             capture_output=True, text=True, check=True, env=os.environ, cwd=tmp)
        print(json.dumps({"steps": rows, "copies": args.copies, **json.loads(run.stdout.splitlines()[-1])}))


if __name__ == "__main__":
    main()
