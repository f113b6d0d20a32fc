"""An evaluation's steps wait on disk (its spool), and every table it gives is the one the steps
taken whole give, to the bit."""

from __future__ import annotations

import gc
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pandera.errors
import polars as pl
import pytest

from pipelines import metrics
from pipelines.evaluation.runs import EPISODE_BY, EpisodeSpec, Spool, evaluate, write_evaluation
from pipelines.simulation.scenario import ScenarioConfig

#: Another process that makes a spool folder at argv[1], holds its lock as a Spool does, says where, and waits.
HOLD_A_SPOOL = """
import fcntl, sys, time
from pathlib import Path
from pipelines.evaluation.runs import OWNER_LOCK
path = Path(sys.argv[1]); path.mkdir(parents=True)
lock = open(path / OWNER_LOCK, "w"); fcntl.flock(lock, fcntl.LOCK_EX)
print(path, flush=True)
time.sleep(600)
"""
SCN = ScenarioConfig(volume="medium", mpr=0.5, duration_s=150.0, warmup_s=30.0)
BYS = (["method", "mpr", "volume", "variant", "fault", "is_cav"], ["method", "is_cav"], ["mpr", "seed", "is_cav"], EPISODE_BY)


@pytest.fixture(scope="module")
def result(session_root):
    specs = [EpisodeSpec(m, ScenarioConfig(**{**SCN.as_dict(), "seed": s})) for m in ("idm", "glosa") for s in (1, 2)]
    return evaluate(specs, session_root, workers=2)


def test_the_steps_wait_on_disk_one_file_per_episode_and_read_back_in_the_order_of_the_episodes(result):
    assert isinstance(result.steps, pl.LazyFrame)
    files = sorted(result.spool.path.glob("*.parquet"))
    assert [f.name for f in files] == [f"{i:06d}.parquet" for i in range(4)]
    assert {f.name for f in result.spool.path.iterdir()} - {f.name for f in files} == {".owner.lock"}
    steps = result.steps.collect()
    assert result.step_rows == steps.height > 0
    assert steps["eval_id"].unique(maintain_order=True).to_list() == result.decisions["eval_id"].to_list()
    assert pl.concat([pl.read_parquet(f) for f in files]).equals(steps)


def test_every_table_equals_the_one_the_steps_taken_whole_give(result, tmp_path):
    steps = result.steps.collect()
    # Every episode's steps in one group-by (`_summarize`), as before the parts and the spool.
    whole = lambda by: metrics._summarize(steps, result.vehicles, result.collisions, result.decisions, by)  # noqa: E731
    # The episode rows were made in the workers, each episode alone.
    assert result.episodes.equals(whole(EPISODE_BY))
    for by in BYS:
        assert result.summary(by).equals(whole(by)), by
    paths = write_evaluation(tmp_path, result)
    assert pl.read_parquet(paths["steps"]).equals(steps)
    assert pl.read_parquet(paths["summary"]).equals(whole(BYS[0]))
    # Relabelled (as the report tests do), still a part at a time, still the same.
    relabelled = result.map(lambda df: df.with_columns(pl.lit("other").alias("variant")))
    assert relabelled.summary(BYS[0]).equals(
        metrics._summarize(relabelled.steps.collect(), relabelled.vehicles, relabelled.collisions,
                          relabelled.decisions, BYS[0]))


def test_a_bad_step_of_one_episode_is_refused_and_nothing_is_written(result, tmp_path):
    bad_id = result.decisions["eval_id"][2]
    bad = result.map(lambda df: df.with_columns(pl.when(pl.col("eval_id") == bad_id).then(-1.0).otherwise(pl.col("v"))
                                                .alias("v")) if "v" in df.collect_schema() else df)
    with pytest.raises(pandera.errors.SchemaErrors, match="Column 'v'") as err:
        write_evaluation(tmp_path / "out", bad)
    assert f"in the steps of episode {bad_id} (glosa, mpr 0.5, medium, seed 1" in err.value.__notes__[0]
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())


def test_the_spool_goes_with_its_result_and_a_dead_process_spool_with_the_next_evaluation(session_root):
    spool = Spool(session_root)
    path = spool.path
    pl.DataFrame({"x": [1]}).write_parquet(spool.file(0))
    del spool
    gc.collect()
    assert not path.exists()
    base = session_root.cache / "evaluations"
    host = socket.gethostname()
    # Spools of another process, alive and then killed: its lock tells, not the pid in its name
    # (here a dead one, as another container's process sharing the host's name would look).
    holder = subprocess.Popen([sys.executable, "-c", HOLD_A_SPOOL, str(base / f"{host}-999999999-other")],
                              stdout=subprocess.PIPE, text=True)
    held = Path(holder.stdout.readline().strip())
    Spool(session_root)
    assert held.exists(), "a live process's spool was removed"
    holder.kill()  # kill -9: the kernel drops its lock
    holder.wait()
    Spool(session_root)
    assert not held.exists()
    # Spools without a lock file (code before it): by pid and host, once a minute old.
    dead, alive, elsewhere, young = (base / f"{host}-999999999-abc", base / f"{host}-{os.getpid()}-keep",
                                     base / "otherhost-999999999-keep", base / f"{host}-999999998-new")
    for d in (dead, alive, elsewhere, young):
        d.mkdir()
    for d in (dead, alive, elsewhere):
        os.utime(d, (time.time() - 120, time.time() - 120))
    Spool(session_root)
    assert not dead.exists() and alive.exists() and elsewhere.exists() and young.exists()
    for d in (alive, elsewhere, young):
        d.rmdir()
