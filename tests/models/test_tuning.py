"""Evaluation returns in SUMO and an Optuna study that resumes."""

import optuna

from models.crr import CRR, CRRConfig
from models.evaluate import policy_returns
from models.tuning import TuningConfig, tune
from tests.models.test_algorithms import INPUTS, bandit


def test_policy_returns_per_member_from_sumo(session_root):
    model = CRR(CRRConfig(seeds=(0, 1), hidden=(16,), batch_size=32), INPUTS)
    evals = policy_returns(model, episodes=1, seed=3, home=str(session_root.home), max_steps=40)
    assert [e["member"] for e in evals] == [0, 1]
    assert all(isinstance(e["return"], float) and e["jerk_mean"] >= 0 for e in evals)


def test_a_study_resumes_from_its_journal(tmp_path, session_root):
    data = bandit(n=300, terminal_share=0.5)
    cfg = TuningConfig(trials=2, seeds=1, epochs=1, steps_per_epoch=3, eval_episodes=1)
    path = tmp_path / "optuna" / "crr.journal"
    base = CRRConfig(hidden=(16,))
    study = tune(data, cfg, path, "crr-test", home=str(session_root.home), base=base)
    assert len(study.trials) == 2 and path.exists()
    again = tune(data, TuningConfig(**{**cfg.__dict__, "trials": 3}), path, "crr-test",
                 home=str(session_root.home), base=base)
    assert len(again.trials) == 3  # continued: one more, not three new
    assert {"actor_lr", "critic_lr", "batch_size", "gamma", "beta"} <= set(again.trials[0].params)
    finished = (optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.PRUNED)
    assert all(t.state in finished for t in again.trials)
    assert 1e-5 <= again.best_params["actor_lr"] <= 1e-3 and again.best_params["batch_size"] in (64, 128, 256, 512)


def test_a_study_never_exceeds_its_trials_however_many_tune_it(tmp_path, session_root):
    """Defect: two runs on one data root gave a 2-trial study 4 trials. A second tuner of the same
    data root is refused while the first holds it, and a trial a killed tuner left RUNNING is
    closed before the study continues to exactly the trials asked for."""
    import pytest

    from pipelines.paths import DataRoot
    from pipelines.writer_lock import DataRootBusy
    from tests.ilsg_assets.writers import hold_lock_elsewhere

    home = tmp_path / "home"
    data = bandit(n=300, terminal_share=0.5)
    cfg = TuningConfig(trials=2, seeds=1, epochs=1, steps_per_epoch=3, eval_episodes=1)
    path = home / "optuna" / "crr.journal"
    base = CRRConfig(hidden=(16,))
    with hold_lock_elsewhere(DataRoot(home), "ilsg tune crr"):
        with pytest.raises(DataRootBusy, match="ilsg tune crr"):
            tune(data, cfg, path, "crr-test", home=str(home), base=base)
    # A tuner killed mid-trial leaves it RUNNING in the journal.
    from models.tuning import journal

    orphan = optuna.create_study(study_name="crr-test", storage=journal(path), direction="maximize",
                                 load_if_exists=True).ask()
    assert orphan.number == 0
    # Reuse the shared SUMO network cache: the episodes of this test run in the session's data root.
    study = tune(data, cfg, path, "crr-test", home=str(session_root.home), base=base)
    states = [t.state for t in study.trials]
    assert states[0] == optuna.trial.TrialState.FAIL
    finished = [s for s in states if s in (optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.PRUNED)]
    assert len(finished) == 2 and len(states) == 3
    again = tune(data, cfg, path, "crr-test", home=str(session_root.home), base=base)
    assert len(again.trials) == 3  # already complete: nothing more
