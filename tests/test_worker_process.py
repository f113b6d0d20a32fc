"""Every worker we spawn can be stopped, even when its parent ignores SIGTERM — as it does after a
Dagster run in a process started in the background (`pipelines/worker_process.py`)."""

from __future__ import annotations

import multiprocessing as mp
import signal
from concurrent.futures import ProcessPoolExecutor

import pytest

from pipelines.worker_process import start_worker


@pytest.fixture
def sigterm_ignored():
    """The parent as Dagster leaves it after `execute_in_process` when SIGINT was ignored at start."""
    from dagster._utils.interrupts import capture_interrupts

    saved = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # `nohup … &`, `make test &`
    try:
        with capture_interrupts():
            pass
        assert signal.getsignal(signal.SIGTERM) == signal.SIG_IGN  # what Dagster leaves behind
        yield
    finally:
        signal.signal(signal.SIGINT, saved[0])
        signal.signal(signal.SIGTERM, saved[1])


def _sigterm() -> int:
    return int(signal.getsignal(signal.SIGTERM))


def test_a_started_worker_ends_on_sigterm_though_its_parent_ignores_it(sigterm_ignored):
    ctx = mp.get_context("spawn")
    with ProcessPoolExecutor(1, mp_context=ctx) as plain:
        assert plain.submit(_sigterm).result() == signal.SIG_IGN  # inherited: terminate() would not end it
    with ProcessPoolExecutor(1, mp_context=ctx, initializer=start_worker) as started:
        assert started.submit(_sigterm).result() == signal.SIG_DFL


def test_a_failed_pool_stops_its_other_worker_though_the_parent_ignores_sigterm(sigterm_ignored):
    """The ensemble pool's failure path (`ensemble_pool.train_ensembles`) in that parent."""
    import time

    import torch

    from models.crr import CRRConfig
    from models.data import TensorData
    from models.inputs import NetworkInput
    from pipelines import features as F
    from pipelines.learning.ensemble_pool import EnsembleJob, train_ensembles

    d, n = 3, 64
    inputs = NetworkInput(tuple(F.STATE_NAMES[:d]), (0.0,) * d, (1.0,) * d, None, (0.0,) * d, (1.0,) * d)
    g = torch.Generator().manual_seed(0)
    data = TensorData(s=torch.randn(n, d, generator=g), a=torch.rand(n, 1, generator=g), r=torch.randn(n, generator=g),
                      s2=torch.randn(n, d, generator=g), terminal=torch.zeros(n), inputs=inputs)
    long = EnsembleJob("crr", CRRConfig(seeds=(0,), hidden=(8,), batch_size=16), inputs, "fp32", 10 ** 7)
    bad = EnsembleJob("crr", CRRConfig(seeds=(0, 1), hidden=(8,), batch_size=16), inputs, "fp32", 2,
                      member_rewards=(0, 5))  # reward rows the data does not have
    before = set(mp.active_children())
    t0 = time.monotonic()
    with pytest.raises(RuntimeError, match="failed in its worker"):
        train_ensembles([(long, data), (bad, data)], workers=2)
    assert time.monotonic() - t0 < 120
    left = [c for c in mp.active_children() if c not in before]
    for child in left:
        child.join(timeout=10)
    assert not [c.pid for c in left if c.is_alive()]
