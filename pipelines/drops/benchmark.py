"""The drop stage's benchmarks: reading a drop and building its MDP, each next to its floor (reading
the same CSV and writing it as parquet) measured in the same run, reported as a ratio with the
peak memory."""

from __future__ import annotations

import shutil
import tempfile
import time
from pathlib import Path

import polars as pl

from pipelines import citysim
from pipelines.drops.ingest import read_drop
from pipelines.lake import RAW_SIGNAL_TIMING, RAW_TRAJECTORIES
from pipelines.drops.mdp import build_transitions
from pipelines.measure import peak_rss_mb
from pipelines.paths import DataRoot
from pipelines.drops.synth import SynthConfig, synthesize_drop


def bench_drop(root: DataRoot, minutes: float, seed: int = 1) -> Path:
    """A synthetic drop of that length, made once and kept in the cache for later benchmark runs."""
    drop = root.cache / "bench" / f"bench_{minutes:g}min_s{seed}"
    if not (drop / citysim.DROP_META_FILE).exists():
        synthesize_drop(drop, SynthConfig(minutes=minutes, seed=seed), root)
    return drop


def _floor(csv: Path, scratch: Path) -> float:
    """The floor of any stage that starts from a drop: read its CSV with polars, write it as parquet."""
    t0 = time.perf_counter()
    pl.read_csv(csv).write_parquet(scratch / "floor.parquet", compression="zstd")
    return time.perf_counter() - t0


def bench_ingest(root: DataRoot, minutes: float = 10.0) -> dict[str, float | int]:
    """Reading + validating + writing a drop's lake tables vs reading its CSV and writing parquet."""
    drop = bench_drop(root, minutes)
    csv = drop / citysim.TRAJECTORIES_FILE
    pl.read_csv(csv).head(1)  # warm the page cache, so neither side pays the disk
    with tempfile.TemporaryDirectory(dir=root.cache) as tmp:
        floor_s = _floor(csv, Path(tmp))
        scratch = DataRoot(Path(tmp) / "home")
        t0 = time.perf_counter()
        parsed = read_drop(drop)
        RAW_TRAJECTORIES.write(scratch, parsed.meta.drop_id, parsed.trajectories)
        RAW_SIGNAL_TIMING.write(scratch, parsed.meta.drop_id, parsed.signal_timing)
        ingest_s = time.perf_counter() - t0
        shutil.rmtree(scratch.home, ignore_errors=True)
    return {"ingest_s": round(ingest_s, 3), "floor_s": round(floor_s, 3),
            "ratio": round(ingest_s / floor_s, 3), "rows": parsed.trajectories.height,
            "minutes": minutes, "peak_rss_mb": round(peak_rss_mb(), 1)}


def bench_mdp(root: DataRoot, minutes: float = 60.0) -> dict[str, float | int]:
    """`ilsg mdp` on a drop (read, validate, build, write the transitions) vs the floor on the same drop."""
    drop = bench_drop(root, minutes)
    csv = drop / citysim.TRAJECTORIES_FILE
    pl.read_csv(csv).head(1)  # warm the page cache
    with tempfile.TemporaryDirectory(dir=root.cache) as tmp:
        floor_s = _floor(csv, Path(tmp))
        t0 = time.perf_counter()
        parsed = read_drop(drop)
        build = build_transitions(parsed.trajectories, parsed.signal_timing, parsed.meta)
        build.transitions.write_parquet(Path(tmp) / "mdp.parquet", compression="zstd")
        mdp_s = time.perf_counter() - t0
    return {"mdp_s": round(mdp_s, 3), "floor_s": round(floor_s, 3), "ratio": round(mdp_s / floor_s, 3),
            "rows": build.transitions.height, "raw_rows": parsed.trajectories.height,
            "episodes": build.transitions["episode_id"].n_unique(), "minutes": minutes,
            "peak_rss_mb": round(peak_rss_mb(), 1)}
