"""The benchmark of training on both cores: the same independent CRR ensembles (as E4's variant
groups) trained one after another in this process against side by side in worker processes of one
torch thread each (`pipelines.learning.ensemble_pool`), in the same run. `ratio` is the speed-up of
the whole call (the workers' start, about 3 s, and the transfers included: short trainings gain
less); `fit_ratio` compares the busiest process's gradient steps only."""

from __future__ import annotations

import dataclasses
import time

from models.crr import CRRConfig
from models.hardware import default_precision, machine
from models.training_speed import bench_data, standardise, tensor_data
from pipelines.learning.ensemble_pool import EnsembleJob, train_ensembles


def bench_pool(ensembles: int = 4, members: int = 20, steps: int = 100, workers: int = 2,
               transitions: int = 30_000, batch_size: int = 256, hidden: tuple[int, ...] = (256, 256)) -> dict:
    """`ensembles` CRR ensembles of `members` seeds, `steps` steps each: one after another here, then in
    `workers` processes; seed-steps/s of both, the fit time per ensemble, and their ratio."""
    data, precision = tensor_data(standardise(bench_data(transitions))), default_precision()
    jobs = [(EnsembleJob("crr", CRRConfig(seeds=tuple(range(k * members, (k + 1) * members)), batch_size=batch_size,
                                          hidden=tuple(hidden)), data.inputs, precision, steps), data)
            for k in range(ensembles)]
    train_ensembles([(dataclasses.replace(jobs[0][0], steps=3), data)], 1)  # warm this process's kernels
    out, raw = {}, {}
    for name, n in (("one_process", 1), ("in_workers", workers)):
        t0 = time.perf_counter()
        trained = train_ensembles(jobs, n)
        wall = time.perf_counter() - t0
        fits = [t.fit_s for t in trained]
        busiest = max(sum(t.fit_s for t in trained if t.pid == pid) for pid in {t.pid for t in trained})
        raw[name] = wall, busiest
        out[name] = {"wall_s": round(wall, 2), "fit_s": [round(f, 2) for f in fits], "busiest_fit_s": round(busiest, 2),
                     "processes": len({t.pid for t in trained}),
                     "seed_steps_per_s": round(ensembles * members * steps / wall, 1)}
    (wall_1, fit_1), (wall_w, fit_w) = raw["one_process"], raw["in_workers"]
    return {"ensembles": ensembles, "members": members, "steps": steps, "workers": workers,
            "precision": precision, "batch_size": batch_size, "hidden": list(hidden),
            "ratio": _ratio(wall_1, wall_w), "fit_ratio": _ratio(fit_1, fit_w),
            **out, **machine()}

def _ratio(a: float, b: float) -> float:
    """a / b of the unrounded seconds, to three significant digits: a tiny call (the workers' start
    dwarfing its steps) gives a small ratio, not a rounded 0 or a division by a rounded 0."""
    return float(f"{a / b:.3g}")
