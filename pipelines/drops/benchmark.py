"""The drop stage's benchmarks: reading a drop into the lake and building its MDP, each next to its
floor (reading the same CSV and writing it as parquet) measured in the same run, reported as a time
ratio with the peak memory.

Every measured side runs in a Python process of its own (`python -m pipelines.drops.benchmark`), so
that the peak memory it reports (ru_maxrss, a process's maximum) is its own; the sides alternate,
`REPEATS` turns each, and the best time counts. A drop longer than an hour is also compared with the
60-minute drop (`peak_rss_vs_60min`): what streaming promises is that the peak does not grow with the
recording.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import polars as pl

from pipelines import citysim
from pipelines.measure import peak_rss_mb
from pipelines.paths import DataRoot

#: Interleaved turns of each side; the best time counts (single runs wander by a third here).
REPEATS = 2
#: The drop every longer one is compared with.
REFERENCE_MINUTES = 60.0


def bench_drop(root: DataRoot, minutes: float, seed: int = 1) -> Path:
    """A synthetic drop of that length, made once and kept in the cache for later benchmark runs."""
    from pipelines.drops.synth import SynthConfig, synthesize_drop

    drop = root.cache / "bench" / f"bench_{minutes:g}min_s{seed}"
    if not (drop / citysim.DROP_META_FILE).exists():
        synthesize_drop(drop, SynthConfig(minutes=minutes, seed=seed), root)
    return drop


def _warm(path: Path) -> None:
    """Read the file once, so that no side pays the disk (the page cache keeps it)."""
    with open(path, "rb") as f:
        while f.read(8 << 20):
            pass


def _side(side: str, drop: Path, scratch: Path) -> dict:
    """One measured side in a fresh process: its time, its peak memory and what it produced."""
    work = Path(tempfile.mkdtemp(prefix=f"{side}-", dir=scratch))
    run = subprocess.run([sys.executable, "-m", "pipelines.drops.benchmark", side, str(drop), str(work)],
                         capture_output=True, text=True)
    if run.returncode:
        raise RuntimeError(f"benchmark side {side!r} failed: {run.stderr.strip()[-2000:]}")
    return json.loads(run.stdout.strip().splitlines()[-1])


def _measure(side: str, drop: Path, scratch: Path) -> dict:
    _warm(drop / citysim.TRAJECTORIES_FILE)
    floors, sides = [], []
    for _ in range(REPEATS):
        floors.append(_side("floor", drop, scratch))
        sides.append(_side(side, drop, scratch))
    best, floor = min(sides, key=lambda r: r["seconds"]), min(floors, key=lambda r: r["seconds"])
    return {"seconds": best["seconds"], "floor_s": floor["seconds"], "ratio": best["seconds"] / floor["seconds"],
            "peak_rss_mb": max(r["peak_rss_mb"] for r in sides),
            "floor_peak_rss_mb": max(r["peak_rss_mb"] for r in floors), "out": best}


def _bench(side: str, root: DataRoot, minutes: float) -> dict:
    drop = bench_drop(root, minutes)
    with tempfile.TemporaryDirectory(dir=root.cache) as tmp:
        m = _measure(side, drop, Path(tmp))
        res = {f"{side}_s": round(m["seconds"], 3), "floor_s": round(m["floor_s"], 3), "ratio": round(m["ratio"], 3),
               **m["out"]["counts"], "minutes": minutes, "peak_rss_mb": round(m["peak_rss_mb"], 1),
               "floor_peak_rss_mb": round(m["floor_peak_rss_mb"], 1)}
        if minutes > REFERENCE_MINUTES:
            ref = bench_drop(root, REFERENCE_MINUTES)
            _warm(ref / citysim.TRAJECTORIES_FILE)
            peak_ref = max(_side(side, ref, Path(tmp))["peak_rss_mb"] for _ in range(REPEATS))
            res["peak_rss_60min_mb"] = round(peak_ref, 1)
            res["peak_rss_vs_60min"] = round(m["peak_rss_mb"] / peak_ref, 3)
    return res


def bench_ingest(root: DataRoot, minutes: float = 10.0) -> dict[str, float | int]:
    """`ingest_drop` (read, validate, convert, write the lake tables) vs reading the CSV and writing parquet."""
    return _bench("ingest", root, minutes)


def bench_mdp(root: DataRoot, minutes: float = 60.0) -> dict[str, float | int]:
    """`ilsg mdp` on a drop (read, validate, build, write the transitions) vs the floor on the same drop."""
    return _bench("mdp", root, minutes)


# ------------------------------------------------------------------------------ the measured sides

def _floor(drop: Path, work: Path) -> dict:
    """The floor of any stage that starts from a drop: read its CSV with polars, write it as parquet."""
    pl.read_csv(drop / citysim.TRAJECTORIES_FILE).write_parquet(work / "floor.parquet", compression="zstd")
    return {}


def _ingest(drop: Path, work: Path) -> dict:
    """What the `raw_drop` asset does: the drop streamed into a lake of its own."""
    from pipelines.drops.ingest import ingest_drop

    root = DataRoot(work / "home")
    root.landing.mkdir(parents=True)
    (root.landing / drop.name).symlink_to(drop.resolve(), target_is_directory=True)
    ingested = ingest_drop(root, drop.name)
    return {"rows": ingested.drop.summary.rows}


def _mdp(drop: Path, work: Path) -> dict:
    """What `ilsg mdp` does: the drop read and checked piece by piece into a scratch parquet file,
    its transitions built bucket by bucket from there, written."""
    from pipelines.atomic import write_atomic
    from pipelines.drops.mdp import drop_transitions

    parsed, build = drop_transitions(drop, scratch=work)
    t = build.transitions
    write_atomic(work / "mdp.parquet", lambda tmp: t.write_parquet(tmp, compression="zstd"))
    return {"rows": t.height, "raw_rows": parsed.summary.rows, "episodes": t["episode_id"].n_unique()}


_SIDES = {"floor": _floor, "ingest": _ingest, "mdp": _mdp}


def _main(argv: list[str]) -> None:
    side, drop, work = argv[0], Path(argv[1]), Path(argv[2])
    t0 = time.perf_counter()
    counts = _SIDES[side](drop, work)
    seconds = time.perf_counter() - t0
    print(json.dumps({"seconds": seconds, "peak_rss_mb": peak_rss_mb(), "counts": counts}))


if __name__ == "__main__":
    _main(sys.argv[1:])
