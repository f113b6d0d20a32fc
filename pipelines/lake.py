"""The parquet lake: one hive-style partition file per (table, drop), written atomically."""

from __future__ import annotations

from dataclasses import dataclass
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


@dataclass(frozen=True)
class LakeTable:
    """A per-drop lake table by its handle, not its name typed again: `RAW_TRAJECTORIES.read(root, drop)`."""

    name: str
    #: What one row is (the pandera model in `pipelines.schemas` that checks it, where there is one).
    about: str

    def path(self, root: DataRoot, drop_id: str) -> Path:
        return root.lake_partition(self.name, drop_id)

    def read(self, root: DataRoot, drop_id: str) -> pl.DataFrame:
        return read_partition(root, self.name, drop_id)

    def write(self, root: DataRoot, drop_id: str, df: pl.DataFrame) -> Path:
        return write_partition(root, self.name, drop_id, df)

    def partitions(self, root: DataRoot) -> list[str]:
        return partitions(root, self.name)


RAW_TRAJECTORIES = LakeTable("raw_trajectories", "a frame of a tracked vehicle, SI units (schemas.RawTrajectories)")
RAW_SIGNAL_TIMING = LakeTable("raw_signal_timing", "a signal state interval (schemas.SignalTiming)")
DROP_MANIFEST = LakeTable("drop_manifest", "the drop: site, fps, study approach, sizes, file hashes")
MDP_TRANSITIONS = LakeTable("mdp_transitions", "a 0.5 s step of a vehicle on the study approach (schemas.MdpTransitions)")
MDP_ACCOUNTING = LakeTable("mdp_accounting", "an input vehicle, kept or dropped with its reason (schemas.MdpAccounting)")
