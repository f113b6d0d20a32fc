"""Where ilsg keeps produced data: one data root, `$ILSG_HOME`, laid out as DESIGN.md says."""

from __future__ import annotations

import os
import subprocess
from dataclasses import dataclass
from pathlib import Path

#: The checkout this package was installed from (editable install); `.ilsg/` lives here by default.
REPO_ROOT = Path(__file__).resolve().parent.parent


def default_home() -> Path:
    """`$ILSG_HOME` if set, else `.ilsg/` in the checkout. Read at call time, never at import."""
    env = os.environ.get("ILSG_HOME")
    return Path(env).expanduser().resolve() if env else REPO_ROOT / ".ilsg"


@dataclass(frozen=True)
class DataRoot:
    """The folders under the data root; every stage asks this object for its paths."""

    home: Path

    @classmethod
    def resolve(cls, home: str | os.PathLike[str] | None = None) -> "DataRoot":
        return cls(Path(home).expanduser().resolve() if home else default_home())

    @property
    def landing(self) -> Path:
        return self.home / "landing"

    @property
    def lake(self) -> Path:
        return self.home / "lake"

    @property
    def registry(self) -> Path:
        return self.home / "registry"

    @property
    def optuna(self) -> Path:
        return self.home / "optuna"

    @property
    def reports(self) -> Path:
        return self.home / "reports"

    @property
    def warehouse(self) -> Path:
        return self.home / "warehouse.duckdb"

    @property
    def dagster(self) -> Path:
        return self.home / "dagster"

    @property
    def cache(self) -> Path:
        """Derived, rebuildable artefacts (SUMO networks)."""
        return self.home / "cache"

    def lake_partition(self, table: str, drop_id: str) -> Path:
        """Hive-style partition file of a per-drop lake table."""
        return self.lake / table / f"drop={drop_id}" / "part-0.parquet"

    def lake_table(self, table: str) -> Path:
        return self.lake / table


def code_version() -> str:
    """The checkout's commit (with '+dirty' for uncommitted changes), else 'unknown'."""
    try:
        sha = subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO_ROOT, capture_output=True, text=True,
                             check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=REPO_ROOT,
                               capture_output=True, text=True, check=True).stdout.strip()
        return sha + ("+dirty" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
