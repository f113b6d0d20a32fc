"""An Optuna study that resumes, and never exceeds its trials however many tune it. The
evaluation is passed in (`models.training.Evaluate`): here the bandit's own return, so that models
are tested without a simulation (SUMO's evaluation is tests/evaluation/test_training_episodes.py)."""

import numpy as np
import optuna
import pytest

from models.crr import CRRConfig
from models.tuning import TuningConfig, rung_survival, tune
from pipelines.learning.studies import journal
from pipelines.paths import DataRoot
from tests.models.test_algorithms import D, bandit

STATES = np.random.default_rng(4).normal(size=(64, D))


def bandit_return(model) -> list[dict]:
    """Each member's return on the bandit (best action 1.0): higher when it acts nearer 1."""
    acts = model.act(STATES)
    return [{"member": e, "return": float(-((acts[e] - 1.0) ** 2).mean())} for e in range(model.members)]


CFG = TuningConfig(trials=2, seeds=1, epochs=1, steps_per_epoch=3)
BASE = CRRConfig(hidden=(16,))


def test_a_study_resumes_from_its_journal(tmp_path):
    data = bandit(n=300, terminal_share=0.5)
    root, path = DataRoot(tmp_path), tmp_path / "optuna" / "crr.journal"
    study = tune(data, CFG, journal(path), "crr-test", bandit_return, root, base=BASE)
    assert len(study.trials) == 2 and path.exists()
    again = tune(data, TuningConfig(**{**CFG.__dict__, "trials": 3}), journal(path), "crr-test", bandit_return, root, base=BASE)
    assert len(again.trials) == 3  # continued: one more, not three new
    assert {"actor_lr", "critic_lr", "batch_size", "gamma", "beta"} <= set(again.trials[0].params)
    finished = (optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.PRUNED)
    assert all(t.state in finished for t in again.trials)
    assert 1e-5 <= again.best_params["actor_lr"] <= 1e-3 and again.best_params["batch_size"] in (64, 128, 256, 512)
    assert again.trials[0].user_attrs["epoch0"][0]["return"] <= 0  # the evaluation's rows, kept per epoch


def test_a_study_never_exceeds_its_trials_however_many_tune_it(tmp_path):
    """Defect: two runs on one data root gave a 2-trial study 4 trials. A second tuner of the same
    data root is refused while the first holds it, and a trial a killed tuner left RUNNING is
    closed before the study continues to exactly the trials asked for."""
    from pipelines.writer_lock import DataRootBusy
    from tests.ilsg_assets.writers import hold_lock_elsewhere

    root = DataRoot(tmp_path / "home")
    data = bandit(n=300, terminal_share=0.5)
    path = root.optuna / "crr.journal"
    with hold_lock_elsewhere(root, "ilsg tune crr"):
        with pytest.raises(DataRootBusy, match="ilsg tune crr"):
            tune(data, CFG, journal(path), "crr-test", bandit_return, root, base=BASE)
    # A tuner killed mid-trial leaves it RUNNING in the journal.
    orphan = optuna.create_study(study_name="crr-test", storage=journal(path), direction="maximize",
                                 load_if_exists=True).ask()
    assert orphan.number == 0
    study = tune(data, CFG, journal(path), "crr-test", bandit_return, root, base=BASE)
    states = [t.state for t in study.trials]
    assert states[0] == optuna.trial.TrialState.FAIL
    finished = [s for s in states if s in (optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.PRUNED)]
    assert len(finished) == 2 and len(states) == 3
    again = tune(data, CFG, journal(path), "crr-test", bandit_return, root, base=BASE)
    assert len(again.trials) == 3  # already complete: nothing more


def test_a_generation_is_one_ensemble_whose_trials_score_as_their_lone_runs(tmp_path):
    """Four trials asked at once, trained together (one ensemble per batch size), evaluated on the
    successive-halving schedule; a pruned trial leaves, and a finished one scores what its lone run
    with the same settings and seeds scores."""
    from models.crr import CRR

    data = bandit(n=400, terminal_share=0.5)
    cfg = TuningConfig(trials=4, seeds=2, epochs=3, steps_per_epoch=4, generation=4, min_epochs=1,
                       reduction_factor=3)
    assert cfg.rungs() == [1, 3]
    study = tune(data, cfg, journal(tmp_path / "s.journal"), "gen", bandit_return, DataRoot(tmp_path), base=BASE)
    states = [t.state for t in study.trials]
    assert len(states) == 4 and optuna.trial.TrialState.PRUNED in states
    assert study.user_attrs["schedule"]["rungs"] == [1, 3] and study.user_attrs["schedule"]["seeds_per_trial"] == 2
    done = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    assert done
    # How the pruner spent the budget: every trial at rung 1, the completed ones at rung 3, the epochs
    # a trial trained on average, and what 1/3 going on at each rung would have spent.
    spent = rung_survival(study)
    assert [r["trials"] for r in spent["rungs"]] == [4, len(done)] and spent["finished"] == 4
    assert spent["rungs"][1]["share"] == spent["rungs"][1]["of_previous"] == len(done) / 4
    assert spent["epochs_per_trial"] == pytest.approx(np.mean([max(t.intermediate_values) for t in study.trials]), abs=1e-3)
    assert spent["textbook_epochs_per_trial"] == pytest.approx(1 + 2 / 3, abs=1e-3)
    for t in done:
        params = {k: v for k, v in t.params.items() if k != "batch_size"}
        lone = CRR(CRRConfig(hidden=(16,), batch_size=t.params["batch_size"], seeds=(0, 1)), data.inputs,
                   member_params=(params, params))
        lone.fit(data, cfg.epochs * cfg.steps_per_epoch)
        assert abs(t.value - np.mean([r["return"] for r in bandit_return(lone)])) < 1e-6


def test_a_trial_another_tuner_closes_mid_ensemble_leaves_it_and_the_others_go_on(tmp_path):
    """A tuner's trial closed by another (its heartbeat looked stopped) while its ensemble trains:
    its next report fails, its members leave, the generation's other trial finishes, and the study
    still reaches its trials."""
    data = bandit(n=300, terminal_share=0.5)
    storage = journal(tmp_path / "s.journal")
    cfg = TuningConfig(trials=2, seeds=1, epochs=1, steps_per_epoch=3, generation=2)
    closed = []

    def evaluate_then_lose_a_trial(model):
        if not closed:  # the other tuner's clean-up, between this one's training and its report
            study = optuna.load_study(study_name="lost", storage=storage)
            running = study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.RUNNING,))
            storage.set_trial_state_values(running[0]._trial_id, optuna.trial.TrialState.FAIL)
            closed.append(running[0].number)
        return bandit_return(model)

    study = tune(data, cfg, storage, "lost", evaluate_then_lose_a_trial, DataRoot(tmp_path), base=BASE)
    states = {t.number: t.state.name for t in study.trials}
    assert states[closed[0]] == "FAIL" and not study.trials[closed[0]].intermediate_values
    assert sum(s in ("COMPLETE", "PRUNED") for s in states.values()) == 2 and "RUNNING" not in states.values()
