"""Tuning spread over worker processes on one study, through the study's shared storage.

`in_workers` starts N processes at once; each runs the same tuner on the same study (`tune`, given by
the caller: `pipelines.learning.recipe.tune_crr`), and Optuna hands each its own trials through the
storage (`pipelines.learning.studies`): the journal file for processes of one machine, PostgreSQL
for any number of machines — there, `ilsg tune --study NAME` on another machine is one more worker.
The storage claims every trial under a lock, so the workers together never run more trials than
asked, and a trial belongs to the worker that runs it until that process ends.

The workers are children of the process that holds the data root's writer lock
(`pipelines.writer_lock`), so they write under it; they die with it (a parent killed with `kill -9`
takes its workers along). Callbacks run in the parent, once per finished trial of any worker.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import queue
import traceback
from collections.abc import Callable

import optuna

from pipelines.learning.studies import WORKER_ATTR, StudyStore
from pipelines.paths import DataRoot
from pipelines.worker_process import start_worker
from pipelines.writer_lock import one_writer

#: Seconds between two looks at the workers while none reports; the longest a worker waits for the others to start.
POLL_S, BARRIER_S = 1.0, 300.0


class WorkerFailed(RuntimeError):
    """A tuning worker raised or died; the message names it and why."""


def _work(index: int, tune: Callable, args: tuple, kwargs: dict, threads: int, start, events) -> None:
    """One worker: the tuner, with a callback that reports each trial it finishes to the parent."""
    import torch

    start_worker()  # stoppable, and ends with its parent: no worker outlives the lock
    torch.set_num_threads(threads)  # the machine's cores shared among the workers

    def report(study: optuna.Study, trial: optuna.trial.FrozenTrial) -> None:
        events.put(("trial", index, trial))

    try:
        # Every worker has opened the study (imports, storage, SUMO evaluator) before any asks for a
        # trial: the first to start does not take the whole study while the others are still loading.
        tune(*args, **kwargs, callbacks=[report], ready=start.wait)
    except BaseException as e:  # noqa: BLE001 - reported to the parent, which raises it
        events.put(("error", index, f"{type(e).__name__}: {e}\n{traceback.format_exc()}"))
        raise SystemExit(1) from None
    events.put(("done", index, None))


def in_workers(root: DataRoot, name: str, workers: int, tune: Callable, args: tuple, kwargs: dict,
               callbacks: list | None = None) -> optuna.Study:
    """Run `tune(*args, **kwargs, callbacks=[…], ready=…)` in `workers` processes on study `name` of
    `root` (each calls `ready()` just before its first trial, and waits there for the others),
    under the data root's writer lock; returns the study once every worker has finished. `callbacks`
    (Optuna's signature, `(study, trial)`) see every worker's trials, in the parent. Raises
    `WorkerFailed` naming the first worker seen to fail, after the others have finished."""
    if workers < 1:
        raise ValueError(f"workers must be at least 1, not {workers}")
    store = StudyStore(root)
    with one_writer(root, f"ilsg tune {name} ({workers} workers)"):
        ctx = mp.get_context("spawn")  # torch and libsumo do not survive a fork
        events = ctx.Queue()
        threads = max(1, (os.cpu_count() or 1) // workers)
        start = ctx.Barrier(workers, timeout=BARRIER_S)
        procs = [ctx.Process(target=_work, args=(i, tune, args, kwargs, threads, start, events),
                             name=f"ilsg-tune-{i}") for i in range(workers)]
        for p in procs:
            p.start()
        study, ended, errors = None, set(), {}
        while len(ended) < workers:
            try:
                kind, index, payload = events.get(timeout=POLL_S)
            except queue.Empty:
                for i, p in enumerate(procs):  # a worker killed outright reports nothing
                    if i not in ended and p.exitcode is not None and events.empty():
                        ended.add(i)
                        errors.setdefault(i, f"exited with code {p.exitcode} without finishing")
                        start.abort()  # the others stop waiting for it
                continue
            if kind == "trial":
                study = study or optuna.load_study(study_name=name, storage=store.storage(name))
                for callback in callbacks or []:
                    callback(study, payload)
            else:
                ended.add(index)
                if kind == "error":
                    errors[index] = payload
                    start.abort()
        for p in procs:
            p.join()
    if errors:  # the first to fail, in the order they were seen (the others may fail of its abort)
        index = next(iter(errors))
        raise WorkerFailed(f"tuning worker {index} of {workers} on study {name}: {errors[index]}")
    return optuna.load_study(study_name=name, storage=store.storage(name))


def trials_by_worker(study: optuna.Study) -> dict[str, list[int]]:
    """Which process ran which trials (`pid@host` → trial numbers), from what each trial records."""
    out: dict[str, list[int]] = {}
    for t in study.get_trials(deepcopy=False):
        owner = t.system_attrs.get(WORKER_ATTR)
        key = f"{owner['pid']}@{owner['host']}" if owner else "unknown"
        out.setdefault(key, []).append(t.number)
    return out
