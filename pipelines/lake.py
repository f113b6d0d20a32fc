"""The parquet lake: one hive-style partition file per (table, drop), written atomically."""

from __future__ import annotations

from pathlib import Path

import polars as pl

from pipelines.atomic import write_atomic
from pipelines.paths import DataRoot


def write_partition(root: DataRoot, table: str, drop_id: str, df: pl.DataFrame) -> Path:
    """Replace the drop's partition of `table` (re-runs are idempotent; readers never see half a file)."""
    target = root.lake_partition(table, drop_id)
    # The partition column lives in the path (hive style); drop_id stays in the file too so a
    # single file read on its own still says where it came from.
    write_atomic(target, lambda tmp: df.write_parquet(tmp, compression="zstd", statistics=True))
    return target


def read_partition(root: DataRoot, table: str, drop_id: str) -> pl.DataFrame:
    path = root.lake_partition(table, drop_id)
    if not path.exists():
        raise FileNotFoundError(f"lake table {table!r} has no partition for drop {drop_id!r} ({path})")
    return pl.read_parquet(path, glob=False)  # paths are literal (a data root may hold `[`, `*`, `?`)


def partitions(root: DataRoot, table: str) -> list[str]:
    base = root.lake_table(table)
    if not base.exists():
        return []
    return sorted(p.name.removeprefix("drop=") for p in base.glob("drop=*") if (p / "part-0.parquet").exists())
