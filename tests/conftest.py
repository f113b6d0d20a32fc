"""Shared fixtures: a data root per test session, the site network, small real synthetic drops."""

from __future__ import annotations

import json
import os
import shutil
import signal
from pathlib import Path

import pytest

from pipelines import citysim
from pipelines.paths import DataRoot
from pipelines.sites import get_site
from pipelines.sites.network import build_network
from pipelines.drops.synth import SynthConfig, synthesize_drop

#: One minute of recording after a 60 s warm-up: a real SUMO drop that takes a few seconds.
SMALL = SynthConfig(minutes=1.0, seed=3, warmup_s=60.0)


@pytest.fixture(scope="session")
def session_root(tmp_path_factory) -> DataRoot:
    return DataRoot(tmp_path_factory.mktemp("ilsg_home"))


@pytest.fixture(autouse=True)
def _isolated_env(monkeypatch, session_root):
    # Nothing a test does may touch the developer's own data root or Dagster instance, and
    # what the CLI exports (ILSG_HOME, ILSG_PROFILE, DAGSTER_HOME) must not leak into the next test.
    saved = dict(os.environ)
    monkeypatch.setenv("ILSG_HOME", str(session_root.home))
    monkeypatch.delenv("ILSG_PROFILE", raising=False)
    monkeypatch.setenv("DAGSTER_HOME", str(session_root.home / "dagster_unused"))
    yield
    os.environ.clear()
    os.environ.update(saved)


@pytest.fixture(scope="session")
def site():
    return get_site("university_alafaya")


@pytest.fixture(scope="session")
def net(site, session_root) -> Path:
    return build_network(site, session_root)


@pytest.fixture(scope="session")
def small_drop(session_root, tmp_path_factory) -> Path:
    """A real synthetic drop (SUMO), shared read-only by the tests."""
    out = tmp_path_factory.mktemp("drops") / "small"
    synthesize_drop(out, SMALL, session_root)
    return out


@pytest.fixture(scope="session")
def small_dataset(small_drop):
    """The MDP dataset of `small_drop` (default config, smoke profile), shared read-only: what a
    training, a tuning worker or the gym environment's support reads."""
    from pipelines.drops.dataset import build_dataset
    from pipelines.drops.ingest import read_drop
    from pipelines.drops.mdp import MdpConfig, build_transitions

    drop = read_drop(small_drop)
    cfg = MdpConfig()
    return build_dataset({"small": build_transitions(drop.trajectories, drop.signal_timing, drop.meta, cfg).transitions},
                         {"small": drop.sha256}, cfg, "smoke")


def copy_drop(src: Path, dst_parent: Path, name: str, max_rows: int | None = None) -> Path:
    """A copy of a drop under a new drop_id, optionally cut to its first rows (for cheap mutation)."""
    dst = dst_parent / name
    dst.mkdir(parents=True)
    shutil.copy(src / citysim.SIGNAL_TIMING_FILE, dst / citysim.SIGNAL_TIMING_FILE)
    if max_rows is None:
        shutil.copy(src / citysim.TRAJECTORIES_FILE, dst / citysim.TRAJECTORIES_FILE)
    else:
        with open(src / citysim.TRAJECTORIES_FILE) as f, open(dst / citysim.TRAJECTORIES_FILE, "w") as g:
            for i, line in enumerate(f):
                if i > max_rows:
                    break
                g.write(line)
    meta = json.loads((src / citysim.DROP_META_FILE).read_text())
    meta["drop_id"] = name
    (dst / citysim.DROP_META_FILE).write_text(json.dumps(meta, indent=2))
    return dst


@pytest.fixture
def tiny_drop(small_drop, tmp_path) -> Path:
    """The first 300 rows of the small drop, in a folder of its own that a test may change."""
    return copy_drop(small_drop, tmp_path / "landing", "tiny", max_rows=300)


@pytest.fixture
def sigterm_ignored():
    """This process as Dagster leaves it after a run when SIGINT was ignored at its start (`nohup …`,
    `make test &`): SIGTERM ignored too, and inherited by every child (pipelines/worker_process.py)."""
    from dagster._utils.interrupts import capture_interrupts

    saved = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        with capture_interrupts():
            pass
        assert signal.getsignal(signal.SIGTERM) == signal.SIG_IGN  # what Dagster leaves behind
        yield
    finally:
        signal.signal(signal.SIGINT, saved[0])
        signal.signal(signal.SIGTERM, saved[1])
