"""Optuna tuning of CRR over the paper's search space (§5.1): actor and critic learning rates,
batch size, γ and β. The objective is the mean over seeds of the evaluation return after each
epoch (`evaluate`, passed in: the SUMO side gives short episodes in the environment that hands
the ego over where the data begins, `pipelines.evaluation.training_episodes`, so a policy that
stalls there scores its low-speed penalties); intermediate values feed the pruner. The study's
storage is passed in too (`pipelines.learning.studies`): running again continues it.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import optuna
from optuna.study import MaxTrialsCallback

from models.crr import CRR, CRRConfig
from models.data import TensorData
from models.training import Evaluate
from pipelines.paths import DataRoot
from pipelines.writer_lock import one_writer


@dataclass(frozen=True)
class TuningConfig:
    """Sizes of a tuning run (from the profile)."""

    trials: int
    seeds: int
    epochs: int
    steps_per_epoch: int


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
         root: DataRoot, base: CRRConfig = CRRConfig(), callbacks: list | None = None) -> optuna.Study:
    """Run trials until the study holds `cfg.trials` finished ones (a re-run resumes), under the
    data root's writer lock (`pipelines.writer_lock`: a second tuner of the same root is refused
    with who holds it), so a study never holds more than `cfg.trials` finished trials."""
    with one_writer(root, f"ilsg tune {study_name}"):
        return _tune(data, cfg, storage, study_name, evaluate, base, callbacks)


def _tune(data, cfg, storage, study_name, evaluate, base, callbacks) -> optuna.Study:
    # The sampler and pruner are not stored with the study (STACK-NOTES): pass them every time.
    study = optuna.create_study(study_name=study_name, storage=storage, direction="maximize",
                                load_if_exists=True, sampler=optuna.samplers.TPESampler(seed=0),
                                pruner=optuna.pruners.MedianPruner(n_startup_trials=2, n_warmup_steps=0))
    # A trial still RUNNING now was left by a process that died (kill -9): no other writer can be
    # running it while this one holds the lock, and a journal has no heartbeat to expire it.
    for t in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.RUNNING,)):
        study.tell(t.number, state=optuna.trial.TrialState.FAIL)

    def objective(trial: optuna.Trial) -> float:
        params = search_space(trial)
        config = dataclasses.replace(base, seeds=tuple(range(cfg.seeds)), **params)
        model = CRR(config, data.inputs)
        score = float("nan")
        for epoch in range(cfg.epochs):
            model.fit(data, cfg.steps_per_epoch)
            evals = evaluate(model)
            score = float(np.mean([e["return"] for e in evals]))
            trial.report(score, epoch)
            trial.set_user_attr(f"epoch{epoch}", evals)
            if trial.should_prune():
                raise optuna.TrialPruned()
        return score

    finished = (optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.PRUNED)
    done = sum(t.state in finished for t in study.trials)
    if done < cfg.trials:
        # The cap is checked after every trial against the storage, not only counted here.
        cap = MaxTrialsCallback(cfg.trials, states=finished)
        study.optimize(objective, n_trials=cfg.trials - done, callbacks=[cap, *(callbacks or [])])
    return study
