"""Where Optuna studies live: one journal file per study under the data root's `optuna/`
(`optuna/<name>.journal`, which Optuna's journal storage locks for processes on one machine).
Every tuner, the CLI, the assets and the warehouse find a study's storage here."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from optuna.storages.journal import JournalFileBackend, JournalFileOpenLock, JournalStorage

from pipelines.paths import DataRoot


def journal(path: Path) -> JournalStorage:
    """A study journal file, locked so that processes of one machine can share it."""
    path.parent.mkdir(parents=True, exist_ok=True)
    return JournalStorage(JournalFileBackend(str(path), lock_obj=JournalFileOpenLock(str(path))))


@dataclass(frozen=True)
class StudyStore:
    """The studies of a data root."""

    root: DataRoot

    def location(self, name: str) -> str:
        """What a card's lineage and `optuna-dashboard` are given: the study's journal file."""
        return str(self.root.optuna / f"{name}.journal")

    def exists(self, name: str) -> bool:
        return Path(self.location(name)).exists()

    def storage(self, name: str):
        """The Optuna storage that holds study `name`."""
        return journal(Path(self.location(name)))
