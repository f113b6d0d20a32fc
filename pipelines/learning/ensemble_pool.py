"""Independent ensembles trained side by side in worker processes, one torch thread each: how E3 and
E4's variant groups, the tuning's and a final training's seeds (TD3's online ones too, each part
with its own SUMO environment) use every core of the machine.

Why processes and not threads: a training step is a chain of small matmuls and elementwise passes,
and torch's intra-op threads share each of them; two processes of one thread each keep their own
caches busy. Measured on this 2-core machine with 25-member CRR ensembles in bf16
(`ilsg bench train --seeds 25 --no-d3rlpy`): one process, one thread 207 seed-steps/s; one process,
two threads 290 (1.40×); two processes side by side 190 + 194 = 384 (1.85×).

A job is everything its worker needs to build the ensemble (`EnsembleJob`), its epochs and curve
episodes (run in the worker), and the data it trains on; both travel to the worker, and the trained
weights back, as `torch.save` bytes (no shared file descriptors to outlive a worker); each epoch's
curve rows come back on a queue as the epoch ends, for the caller's progress. The parent rebuilds the
ensemble from the job and loads them, so what it gets is what training in the parent would have
given (tests/learning/test_variant_ensembles.py, test_ensemble_pool.py).
"""

from __future__ import annotations

import contextlib
import io
import multiprocessing as mp
import os
import queue
import time
from collections.abc import Callable, Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass, field

import torch

from models import algorithm_class
from models.algorithm import Algorithm, AlgorithmConfig
from models.data import TensorData
from models.inputs import NetworkInput
from models.training import TrainingRun, epoch_sizes, train_offline, train_online_run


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
    #: Epochs of the steps, and the curve's evaluation after each (`curve_evaluator`'s keyword
    #: arguments, its episodes run in the worker; None: no curve).
    epochs: int = 1
    curve: dict | None = None
    #: An online job (TD3): the loop's settings (`models.online.OnlineConfig.as_dict()`), the
    #: environment's scenario and data root; `steps` are then environment steps per member, the
    #: job has no data, and its curve is one evaluation after training (`train_online_run`).
    online: dict | None = None

    def build(self) -> Algorithm:
        return algorithm_class(self.algo)(self.config, self.inputs, precision=self.precision,
                                          member_params=self.member_params, member_inputs=self.member_inputs,
                                          member_rewards=self.member_rewards)


@dataclass
class TrainedEnsemble:
    """A job's trained ensemble, with where and how long it trained (lineage, the paper profile)."""

    model: Algorithm
    history: list[dict]
    evaluation_curve: list[dict]
    #: Seconds of gradient steps in the worker (without its start, the transfers and the curve),
    #: the curve evaluation's seconds after each epoch, the worker's process id and the wall-clock
    #: interval (time.time()) the training ran in.
    fit_s: float
    curve_s: list[float]
    pid: int
    started: float
    ended: float
    #: An online job's training episodes and loop settings (`TrainingRun`'s).
    online_episodes: list[dict] = field(default_factory=list)
    online_config: dict | None = None

    def timing(self) -> dict:
        return {"fit_s": round(self.fit_s, 3), "curve_s": [round(x, 3) for x in self.curve_s], "pid": self.pid,
                "started": self.started, "ended": self.ended}


def _dumps(obj) -> bytes:
    buf = io.BytesIO()
    torch.save(obj, buf)
    return buf.getvalue()


def _loads(blob: bytes):
    return torch.load(io.BytesIO(blob), weights_only=False)


#: Called after each epoch of a job: (job index, epoch, epochs, the epoch's curve rows).
EpochDone = Callable[[int, int, int, list[dict]], None]
#: Seconds between two looks at the workers for reported epochs; the longest a finished job's last
#: epoch may take to arrive.
POLL_S, EPOCH_WAIT_S = 0.5, 60.0


def _train(index: int, job: EnsembleJob, data: TensorData, epoch_done: EpochDone | None = None) -> dict:
    model = job.build()
    evaluator = None
    if job.curve:  # libsumo only where a curve is asked for
        from pipelines.evaluation.training_episodes import curve_evaluator

        evaluator = curve_evaluator(**job.curve)
    curve_s: list[float] = []

    def evaluate(m) -> list[dict]:
        t = time.perf_counter()
        try:
            return evaluator(m)
        finally:
            curve_s.append(time.perf_counter() - t)

    started, t0 = time.time(), time.perf_counter()
    progress = (lambda e, n, rows: epoch_done(index, e, n, rows)) if epoch_done else None
    try:
        if job.online:
            run = _train_online(model, job.online, evaluate if evaluator else None, progress)
        else:
            run = train_offline(model, data, job.steps, job.epochs, evaluate if evaluator else None, progress)
    finally:
        if evaluator is not None:
            evaluator.close()
    fit_s = time.perf_counter() - t0 - sum(curve_s)
    return {"state": {name: m.state_dict() for name, m in model.modules().items()}, "steps": model.steps,
            "member_history": model.member_history, "history": run.history,
            "evaluation_curve": run.evaluation_curve, "online_episodes": run.online_episodes,
            "online_config": run.online_config, "fit_s": fit_s, "curve_s": curve_s, "pid": os.getpid(),
            "started": started, "ended": time.time()}


def _train_online(model: Algorithm, online: dict, evaluate, progress) -> TrainingRun:
    from models.online import OnlineConfig
    from pipelines.simulation.gym_env import SpeedGuidanceEnv

    def env() -> SpeedGuidanceEnv:
        return SpeedGuidanceEnv(scenario=online["scenario"], home=online["home"])

    return train_online_run(model, env, OnlineConfig(**online["config"]), evaluate, progress)


def _finish(job: EnsembleJob, out: dict) -> TrainedEnsemble:
    model = job.build()
    for name, m in model.modules().items():
        m.load_state_dict(out["state"][name])
    model.steps, model.member_history = out["steps"], out["member_history"]
    return TrainedEnsemble(model, out["history"], out["evaluation_curve"], out["fit_s"], out["curve_s"],
                           out["pid"], out["started"], out["ended"], out["online_episodes"], out["online_config"])


def _epochs(job: EnsembleJob) -> int:
    """The epochs a job reports: an online run reports once, at its end."""
    return 1 if job.online else len(epoch_sizes(job.steps, job.epochs))


#: In a worker: the queue its epochs are reported on (set by `_start_worker`).
_EPOCHS = None


def _report_epoch(index: int, epoch: int, epochs: int, rows: list[dict]) -> None:
    _EPOCHS.put((index, epoch, epochs, rows))


def _work(index: int, blob: bytes) -> bytes:
    job, data = _loads(blob)
    return _dumps(_train(index, job, data, _report_epoch))


def _start_worker(epochs_queue) -> None:
    from pipelines.worker_process import start_worker

    global _EPOCHS
    _EPOCHS = epochs_queue
    start_worker()
    torch.set_num_threads(1)


def train_ensembles(jobs: list[tuple[EnsembleJob, TensorData]], workers: int,
                    done: Callable[[int, TrainedEnsemble], None] | None = None,
                    epoch_done: EpochDone | None = None) -> list[TrainedEnsemble]:
    """Train every (job, data) — in this process one after another when `workers` is 1 or there is
    one job, else in min(workers, jobs) spawned processes of one torch thread each, longest job
    first. `epoch_done(index, epoch, epochs, rows)` after each epoch of a job and `done(index,
    trained)` as each job ends, both here, in the order they happen. Returns the jobs' results in
    their order; a worker's error is raised here, naming the job."""
    if workers < 1:
        raise ValueError(f"workers must be at least 1, not {workers}")
    results: list[TrainedEnsemble | None] = [None] * len(jobs)
    for i, trained in _run(jobs, workers, epoch_done):
        results[i] = trained
        if done:
            done(i, trained)
    return results  # type: ignore[return-value]


def _run(jobs, workers, epoch_done) -> Iterator[tuple[int, TrainedEnsemble]]:
    if workers == 1 or len(jobs) <= 1:
        for i, (job, data) in enumerate(jobs):
            yield i, _finish(job, _train(i, job, data, epoch_done))
        return
    # The biggest ensembles first, so that the last job to start is a small one.
    order = sorted(range(len(jobs)), key=lambda i: -len(jobs[i][0].config.seeds))
    ctx = mp.get_context("spawn")
    epochs = ctx.Queue()
    reported = [0] * len(jobs)

    def take(item) -> None:
        reported[item[0]] += 1
        if epoch_done:
            epoch_done(*item)

    pool = ProcessPoolExecutor(max_workers=min(workers, len(jobs)), mp_context=ctx, initializer=_start_worker,
                               initargs=(epochs,))
    try:
        futures = {pool.submit(_work, i, _dumps(jobs[i])): i for i in order}
        pending = set(futures)
        while pending:
            finished, pending = wait(pending, timeout=POLL_S, return_when=FIRST_COMPLETED)
            with contextlib.suppress(queue.Empty):
                while True:
                    take(epochs.get_nowait())
            for future in finished:
                i = futures[future]
                try:
                    out = _loads(future.result())
                except Exception as e:
                    job = jobs[i][0]
                    raise RuntimeError(f"training ensemble {i + 1} of {len(jobs)} ({job.algo}, "
                                       f"{len(job.config.seeds)} members) failed in its worker: "
                                       f"{type(e).__name__}: {e}") from e
                # Its epochs were put on the queue before it returned; they may still be on the way.
                while reported[i] < _epochs(jobs[i][0]):
                    take(epochs.get(timeout=EPOCH_WAIT_S))
                yield i, _finish(jobs[i][0], out)
    except BaseException:
        # A failed job (or a caller that stops): the other workers' jobs are not waited for, they
        # may run for hours. The executor has no public way to stop a running task.
        # SIGKILL, not SIGTERM: a worker still starting may ignore SIGTERM (`pipelines.worker_process`).
        for process in list(getattr(pool, "_processes", {}).values()):
            process.kill()
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown()

