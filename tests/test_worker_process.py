"""Every worker we spawn can be stopped, even when its parent ignores SIGTERM — as it does after a
Dagster run in a process started in the background (`pipelines/worker_process.py`; the fixture
`sigterm_ignored` in conftest). The ensemble pool's failure path in that state:
tests/learning/test_variant_ensembles.py."""

from __future__ import annotations

import multiprocessing as mp
import signal
from concurrent.futures import ProcessPoolExecutor

import dagster as dg

from pipelines.worker_process import keep_sigterm, start_worker


def _sigterm() -> int:
    return int(signal.getsignal(signal.SIGTERM))


def test_a_started_worker_ends_on_sigterm_though_its_parent_ignores_it(sigterm_ignored):
    ctx = mp.get_context("spawn")
    with ProcessPoolExecutor(1, mp_context=ctx) as plain:
        assert plain.submit(_sigterm).result() == signal.SIG_IGN  # inherited: terminate() would not end it
    with ProcessPoolExecutor(1, mp_context=ctx, initializer=start_worker) as started:
        assert started.submit(_sigterm).result() == signal.SIG_DFL


@dg.op
def _noop() -> None:
    pass


@dg.job
def _tiny_job() -> None:
    _noop()


def test_the_main_job_keeps_its_sigterm_across_a_dagster_run():
    """A real in-process run with SIGINT ignored: Dagster leaves SIGTERM ignored, `keep_sigterm` (what
    `main_job._execute` runs in) puts it back."""
    saved = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    try:
        assert _tiny_job.execute_in_process().success
        assert signal.getsignal(signal.SIGTERM) == signal.SIG_IGN  # what the run leaves behind
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        with keep_sigterm():
            assert _tiny_job.execute_in_process().success
        assert signal.getsignal(signal.SIGTERM) == signal.SIG_DFL
    finally:
        signal.signal(signal.SIGINT, saved[0])
        signal.signal(signal.SIGTERM, saved[1])
