"""Independent ensembles trained side by side in worker processes, one torch thread each: how E3 and
E4's variant groups use every core of the machine.

Why processes and not threads: a training step is a chain of small matmuls and elementwise passes,
and torch's intra-op threads share each of them; two processes of one thread each keep their own
caches busy. Measured on this 2-core machine with 25-member CRR ensembles in bf16
(`ilsg bench train --seeds 25 --no-d3rlpy`): one process, one thread 207 seed-steps/s; one process,
two threads 290 (1.40×); two processes side by side 190 + 194 = 384 (1.85×).

A job is everything its worker needs to build the ensemble (`EnsembleJob`) and the data it trains
on; both travel to the worker, and the trained weights back, as `torch.save` bytes (no shared file
descriptors to outlive a worker). The parent rebuilds the ensemble from the job and loads them, so
what it gets is what training in the parent would have given (tests/learning/test_ensemble_pool.py).
"""

from __future__ import annotations

import io
import multiprocessing as mp
import os
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass

import torch

from models import algorithm_class
from models.algorithm import Algorithm, AlgorithmConfig
from models.data import TensorData
from models.inputs import NetworkInput
from models.training import train_offline


@dataclass(frozen=True)
class EnsembleJob:
    """One ensemble to train: its algorithm, config, encoding and member views, and its steps."""

    algo: str
    config: AlgorithmConfig
    inputs: NetworkInput
    precision: str
    steps: int
    member_inputs: tuple[NetworkInput, ...] | None = None
    member_rewards: tuple[int, ...] | None = None
    member_params: tuple[dict, ...] | None = None

    def build(self) -> Algorithm:
        return algorithm_class(self.algo)(self.config, self.inputs, precision=self.precision,
                                          member_params=self.member_params, member_inputs=self.member_inputs,
                                          member_rewards=self.member_rewards)


@dataclass
class TrainedEnsemble:
    """A job's trained ensemble, with where and how long it trained (lineage, the paper profile)."""

    model: Algorithm
    history: list[dict]
    #: Seconds of `fit` in the worker (without its start and the transfers), its process id and
    #: the wall-clock interval (time.time()) the fit ran in.
    fit_s: float
    pid: int
    started: float
    ended: float

    def timing(self) -> dict:
        return {"fit_s": round(self.fit_s, 3), "pid": self.pid, "started": self.started, "ended": self.ended}


def _dumps(obj) -> bytes:
    buf = io.BytesIO()
    torch.save(obj, buf)
    return buf.getvalue()


def _loads(blob: bytes):
    return torch.load(io.BytesIO(blob), weights_only=False)


def _train(job: EnsembleJob, data: TensorData) -> dict:
    model = job.build()
    started, t0 = time.time(), time.perf_counter()
    run = train_offline(model, data, job.steps, 1)
    fit_s = time.perf_counter() - t0
    return {"state": {name: m.state_dict() for name, m in model.modules().items()}, "steps": model.steps,
            "member_history": model.member_history, "history": run.history, "fit_s": fit_s, "pid": os.getpid(),
            "started": started, "ended": time.time()}


def _finish(job: EnsembleJob, out: dict) -> TrainedEnsemble:
    model = job.build()
    for name, m in model.modules().items():
        m.load_state_dict(out["state"][name])
    model.steps, model.member_history = out["steps"], out["member_history"]
    return TrainedEnsemble(model, out["history"], out["fit_s"], out["pid"], out["started"], out["ended"])


def _work(blob: bytes) -> bytes:
    job, data = _loads(blob)
    return _dumps(_train(job, data))


def _start_worker() -> None:
    from pipelines.learning.workers import die_with_parent

    die_with_parent()
    torch.set_num_threads(1)


def train_ensembles(jobs: list[tuple[EnsembleJob, TensorData]], workers: int,
                    done: Callable[[int, TrainedEnsemble], None] | None = None) -> list[TrainedEnsemble]:
    """Train every (job, data) — in this process one after another when `workers` is 1 or there is
    one job, else in min(workers, jobs) spawned processes of one torch thread each, longest job
    first. `done(index, trained)` as each ends (in the order they end). Returns them in the jobs'
    order; a worker's error is raised here, naming the job."""
    if workers < 1:
        raise ValueError(f"workers must be at least 1, not {workers}")
    results: list[TrainedEnsemble | None] = [None] * len(jobs)
    for i, trained in _run(jobs, workers):
        results[i] = trained
        if done:
            done(i, trained)
    return results  # type: ignore[return-value]


def _run(jobs, workers) -> Iterator[tuple[int, TrainedEnsemble]]:
    if workers == 1 or len(jobs) <= 1:
        for i, (job, data) in enumerate(jobs):
            yield i, _finish(job, _train(job, data))
        return
    # The biggest ensembles first, so that the last job to start is a small one.
    order = sorted(range(len(jobs)), key=lambda i: -len(jobs[i][0].config.seeds))
    with ProcessPoolExecutor(max_workers=min(workers, len(jobs)), mp_context=mp.get_context("spawn"),
                             initializer=_start_worker) as pool:
        futures = {pool.submit(_work, _dumps(jobs[i])): i for i in order}
        try:
            for future in as_completed(futures):
                i = futures[future]
                try:
                    out = _loads(future.result())
                except Exception as e:
                    job = jobs[i][0]
                    raise RuntimeError(f"training ensemble {i + 1} of {len(jobs)} ({job.algo}, "
                                       f"{len(job.config.seeds)} members) failed in its worker: "
                                       f"{type(e).__name__}: {e}") from e
                yield i, _finish(jobs[i][0], out)
        finally:
            for f in futures:
                f.cancel()
