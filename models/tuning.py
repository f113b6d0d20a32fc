"""Optuna tuning of CRR over the paper's search space (§5.1): actor and critic learning rates,
batch size, γ and β — the paper's 100 trials, spent where they tell.

- **Generations as one ensemble.** `generation` trials are asked from the study at once (ask/tell,
  the same TPE sampler and search space) and trained as one ensemble of trials × seeds members,
  each member with its trial's learning rates, γ and β (`member_params`; a member trains exactly
  as its lone run would). Members share a batch size, so a generation is split into one ensemble
  per batch size. A pruned trial's members leave the ensemble (`keep_members`).
- **A pruned budget.** The trials are evaluated after the epochs of the schedule (`rungs`:
  `min_epochs`·ηᵏ, and the last epoch) and Optuna's successive-halving pruner stops those in the
  worse part of their rung; the search runs on `seeds` seeds per trial, fewer than the final
  retrain's (the profile says both); each choice is recorded in the study's user attributes.
- The objective is the mean over a trial's seeds of the evaluation return at its last rung
  (`evaluate`, passed in: the SUMO side gives short episodes in the environment that hands the
  ego over where the data begins, so a policy that stalls there scores its low-speed penalties).
- The study's storage is passed in (`pipelines.learning.studies`): running again continues it,
  and tuning holds the data root's writer lock, so a study never holds more finished trials than
  asked for.
- **One sampler seed per tuner.** Each tuning process seeds its TPE sampler with the number of the
  first trial it gets (`sampler_seed`, recorded on every trial it runs): a lone tuner of a new study
  draws with seed 0, as it always did, and tuners that share a study (workers, machines, a run
  resumed after a kill) do not repeat one another's random draws.
"""

from __future__ import annotations

import dataclasses
import logging
import warnings
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import optuna

from models.crr import CRR, CRRConfig
from models.data import TensorData
from models.shared_studies import NoTrialLeft
from models.training import Evaluate
from pipelines.paths import DataRoot
from pipelines.writer_lock import one_writer

FINISHED = (optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.PRUNED)

_log = logging.getLogger(__name__)


@dataclass(frozen=True)
class TuningConfig:
    """Sizes of a tuning run (from the profile)."""

    #: Finished trials the study should hold (the paper: 100).
    trials: int
    #: Seeds per trial during the search (the final retrain uses the profile's `train_seeds`).
    seeds: int
    #: Epochs × gradient steps of a trial that is never pruned (the paper: 250 × 200).
    epochs: int
    steps_per_epoch: int
    #: Trials asked at once and trained as one ensemble (per batch size).
    generation: int = 1
    #: The first rung of the evaluation schedule (epochs) and the reduction factor η of successive halving.
    min_epochs: int = 1
    reduction_factor: int = 3

    def rungs(self) -> list[int]:
        """Epochs after which the trials are evaluated (1-based): min_epochs·ηᵏ up to the last epoch."""
        out, r = [], max(1, self.min_epochs)
        while r < self.epochs:
            out.append(r)
            r *= self.reduction_factor
        return [*out, self.epochs]

    def pruner(self) -> optuna.pruners.BasePruner:
        return optuna.pruners.SuccessiveHalvingPruner(min_resource=max(1, self.min_epochs),
                                                      reduction_factor=self.reduction_factor)


def search_space(trial: optuna.Trial) -> dict:
    """The paper's hyperparameter group."""
    return {
        "actor_lr": trial.suggest_float("actor_lr", 1e-5, 1e-3, log=True),
        "critic_lr": trial.suggest_float("critic_lr", 1e-5, 1e-3, log=True),
        "batch_size": trial.suggest_categorical("batch_size", [64, 128, 256, 512]),
        "gamma": trial.suggest_float("gamma", 0.9, 0.999),
        "beta": trial.suggest_float("beta", 0.1, 2.0, log=True),
    }


def tune(data: TensorData, cfg: TuningConfig, storage, study_name: str, evaluate: Evaluate,
         root: DataRoot, base: CRRConfig = CRRConfig(), callbacks: list | None = None,
         precision: str = "fp32", ready: Callable[[], None] | None = None) -> optuna.Study:
    """Run generations until the study holds `cfg.trials` finished trials (a re-run resumes), under
    the data root's writer lock (`pipelines.writer_lock`: a second tuner of the same root is
    refused with who holds it). `callbacks(study, frozen_trial)` after each finished trial; `ready()`
    once the study is open, just before the first trial is asked (workers wait there for each other)."""
    with one_writer(root, f"ilsg tune {study_name}"):
        return _tune(data, cfg, storage, study_name, evaluate, base, callbacks or [], precision, ready)


def _tune(data, cfg: TuningConfig, storage, study_name, evaluate, base, callbacks, precision,
          ready=None) -> optuna.Study:
    # The sampler and pruner are not stored with the study (STACK-NOTES): pass them every time.
    study = optuna.create_study(study_name=study_name, storage=storage, direction="maximize",
                                load_if_exists=True, sampler=sampler_for(0),
                                pruner=cfg.pruner())
    seed = None  # this process's sampler seed, from its first trial (`sampler_for`)
    if ready is not None:
        ready()
    study.set_user_attr("schedule", {"generation": cfg.generation, "seeds_per_trial": cfg.seeds,
                                     "rungs": cfg.rungs(), "pruner": "successive_halving",
                                     "reduction_factor": cfg.reduction_factor, "min_epochs": cfg.min_epochs,
                                     "steps_per_epoch": cfg.steps_per_epoch, "precision": precision})
    while True:
        # Before every generation, as Optuna's `optimize` does before every trial: a tuner that died
        # meanwhile (another machine's) has its trial retried by those still going.
        close_orphans(study)
        done = len(study.get_trials(deepcopy=False, states=FINISHED))
        if done >= cfg.trials:
            return study
        trials, full = [], False
        for _ in range(min(cfg.generation, cfg.trials - done)):
            try:
                trial = study.ask()
            except NoTrialLeft:  # other tuners hold the rest: run what this one got, then stop
                full = True
                break
            if seed is None:  # before any parameter is drawn: TPE draws them at `suggest_*`
                seed = trial.number
                study.sampler = sampler_for(seed)
            trial.set_user_attr("sampler_seed", seed)
            trials.append(trial)
        for batch_size, group in _by_batch_size(trials).items():
            _run_group(study, group, batch_size, data, cfg, evaluate, base, callbacks, precision)
        if full:
            return study


def sampler_for(seed: int) -> optuna.samplers.BaseSampler:
    """The search's sampler, seeded: with one seed for every tuner, two workers drew the same
    settings (a paper-profile generation of 16 was the same 16 trials in both)."""
    return optuna.samplers.TPESampler(seed=seed)


def close_orphans(study: optuna.Study, running: list[optuna.trial.FrozenTrial] | None = None) -> None:
    """Fail the trials a process that died (kill -9) left RUNNING. A trial still running may also
    belong to another tuner of a shared study: the shared storages (`pipelines.learning.studies`)
    fail only the first kind. `running` is what the caller read (default: read now); another tuner
    may finish one of them in the meantime, which leaves nothing to close.

    A storage with heartbeats (PostgreSQL) first fails the trials whose heartbeat stopped (another
    machine's tuner that died) and, through its stale-trial callback, queues each once more with the
    same settings; Optuna does that only inside `Study.optimize`, which a tuner that asks and tells
    never calls. A study already full has no room for the retry."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        try:
            optuna.storages.fail_stale_trials(study)
        except NoTrialLeft:
            pass
    if running is None:
        running = study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.RUNNING,))
    for t in running:  # (finished since it was read: the tell skips it, or the storage refuses it)
        study.tell(t.number, state=optuna.trial.TrialState.FAIL, skip_if_finished=True)


def _by_batch_size(trials: list[optuna.Trial]) -> dict[int, list[tuple[optuna.Trial, dict]]]:
    groups: dict[int, list] = {}
    for t in trials:
        params = search_space(t)
        groups.setdefault(params["batch_size"], []).append((t, params))
    return groups


def group_ensemble(group, batch_size: int, seeds: int, base: CRRConfig) -> tuple[CRRConfig, tuple[dict, ...]]:
    """The config and per-member settings of one batch size's trials as one ensemble: trial i's seed s
    is member i·S + s, with the trial's learning rates, γ and β."""
    config = dataclasses.replace(base, batch_size=batch_size, seeds=tuple(range(seeds)) * len(group))
    return config, tuple({k: v for k, v in params.items() if k != "batch_size"} for _, params in group
                         for _ in range(seeds))


def _run_group(study, group, batch_size: int, data: TensorData, cfg: TuningConfig, evaluate: Evaluate,
               base: CRRConfig, callbacks: list[Callable], precision: str) -> None:
    """One ensemble for the trials of one batch size (`group_ensemble`), pruned rung by rung."""
    S = cfg.seeds
    config, member_params = group_ensemble(group, batch_size, S, base)
    model = CRR(config, data.inputs, member_params=member_params, precision=precision)
    alive = list(range(len(group)))  # trials still in the ensemble, in member order
    rungs, done_epochs = cfg.rungs(), 0
    for rung in rungs:
        model.fit(data, (rung - done_epochs) * cfg.steps_per_epoch)
        done_epochs = rung
        evals = evaluate(model)
        keep = []
        for pos, i in enumerate(alive):
            trial, rows = group[i][0], evals[pos * S:(pos + 1) * S]
            score = float(np.mean([r["return"] for r in rows]))
            try:
                trial.report(score, rung)
                trial.set_user_attr(f"epoch{rung - 1}", [{**r, "member": s} for s, r in enumerate(rows)])
                if rung == rungs[-1]:
                    _finish(study, trial, callbacks, value=score)
                elif trial.should_prune():
                    _finish(study, trial, callbacks, state=optuna.trial.TrialState.PRUNED)
                else:
                    keep.append(pos)
            except optuna.exceptions.UpdateFinishedTrialError:
                # Another tuner closed it (its heartbeat looked stopped, and it queued a retry): its
                # members leave the ensemble, the other trials go on.
                _log.warning("trial %s was closed by another tuner at epoch %s: dropped from this ensemble",
                             trial.number, rung)
        if not keep:
            return
        if len(keep) < len(alive):
            model.keep_members([pos * S + s for pos in keep for s in range(S)])
            alive = [alive[pos] for pos in keep]


def _finish(study, trial, callbacks, value: float | None = None, state=None) -> None:
    # skip_if_finished: closed by another tuner since its last report, it stays as that one left it.
    if value is not None:
        study.tell(trial, value, skip_if_finished=True)
    else:
        study.tell(trial, state=state, skip_if_finished=True)
    frozen = study.trials[trial.number]
    for cb in callbacks:
        cb(study, frozen)


def textbook_reach(rungs: list[int], reduction_factor: int) -> list[float]:
    """The share of a study's trials that reach each rung if 1/η of those at a rung go on (synchronous
    successive halving)."""
    return [reduction_factor ** -k for k in range(len(rungs))]


def epochs_per_trial(rungs: list[int], reach: list[float]) -> float:
    """Epochs a trial trains on average, from the share of the trials that reach each rung."""
    return sum(r * (e - (rungs[k - 1] if k else 0)) for k, (e, r) in enumerate(zip(rungs, reach)))


def rung_survival(study: optuna.Study) -> dict:
    """How the pruner spent the study's budget: the finished trials evaluated at each rung of its
    schedule (`schedule` user attribute), their share of all finished trials and of the previous
    rung's, and the epochs a finished trial trained on average against the textbook's 1/η per rung.
    Optuna's successive halving promotes a trial when it is in the top 1/η of the values reported
    at its rung so far (the best, while fewer than η have), so the first trials to reach a rung go on
    and a study keeps more than 1/η; how many more is measured here, not assumed."""
    schedule = study.user_attrs.get("schedule") or {}
    finished = study.get_trials(deepcopy=False, states=FINISHED)
    rungs = schedule.get("rungs") or sorted({s for t in finished for s in t.intermediate_values})
    counts = [sum(r in t.intermediate_values for t in finished) for r in rungs]
    n = len(finished)
    reach = [c / n if n else 0.0 for c in counts]
    out = {"finished": n, "rungs": [{"epoch": r, "trials": c, "share": round(s, 4),
                                     "of_previous": round(c / counts[k - 1], 4) if k and counts[k - 1] else None}
                                    for k, (r, c, s) in enumerate(zip(rungs, counts, reach))],
           "epochs_per_trial": round(epochs_per_trial(rungs, reach), 3) if n else None}
    if "reduction_factor" in schedule:
        textbook = textbook_reach(rungs, schedule["reduction_factor"])
        out["textbook_epochs_per_trial"] = round(epochs_per_trial(rungs, textbook), 3)
    return out
