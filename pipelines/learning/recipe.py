"""The training recipe, once: a dataset's training split → an algorithm and its config → training
with its SUMO evaluation curve → a registered version with lineage. The `learning` assets, `ilsg
train`, `ilsg tune` and the E3/E4 retraining all go through here, so a version is made the same
way wherever it is made.

Sizes come from the profile unless given (the CLI's options); the curve's episodes run in the
policy's own control zone (`pipelines.evaluation.training_episodes.curve_evaluator`).
"""

from __future__ import annotations

from collections.abc import Callable
from models import algorithm_class
from models.data import network_input, training_split
from models.registry import Registry
from models.training import TrainingRun, train_offline, train_online_run
from pipelines.drops.dataset import Dataset
from pipelines.evaluation.training_episodes import curve_evaluator, training_scenario
from pipelines.learning.studies import StudyStore
from pipelines.paths import DataRoot
from pipelines.profiles import Profile

Progress = Callable[[int, int, list[dict]], None]


def _evaluator(root: DataRoot, ds: Dataset, episodes: int):
    return curve_evaluator(episodes, home=str(root.home), site=ds.manifest.get("site")) if episodes else None


def _register(root: DataRoot, profile: Profile, ds: Dataset, run: TrainingRun, optuna: dict | None) -> dict:
    return Registry(root).register(run.model, dataset_manifest=ds.manifest, history=run.history, profile=profile.name,
                                   optuna=optuna, evaluation_curve=run.evaluation_curve,
                                   evaluation=run.card_evaluation())


def offline_version(root: DataRoot, profile: Profile, ds: Dataset, algo: str, *, params: dict | None = None,
                    optuna: dict | None = None, steps: int | None = None, epochs: int | None = None,
                    eval_episodes: int | None = None, seeds: tuple[int, ...] | None = None,
                    register: bool = True, progress: Progress | None = None) -> tuple[TrainingRun, dict | None]:
    """Train an offline algorithm (crr, bc, bcq) on `ds`'s training split with `params` over its
    config's defaults; register it unless `register` is False. Returns the run and the card."""
    data = training_split(ds)
    cls = algorithm_class(algo)
    config = cls.config_class(seeds=seeds or tuple(range(profile.train_seeds)), **(params or {}))
    model = cls(config, data.inputs)
    episodes = profile.train_eval_episodes if eval_episodes is None else eval_episodes
    run = train_offline(model, data, steps or profile.train_steps, epochs or profile.train_epochs,
                        _evaluator(root, ds, episodes), progress)
    return run, (_register(root, profile, ds, run, optuna) if register else None)


def online_version(root: DataRoot, profile: Profile, ds: Dataset, *, steps: int | None = None,
                   eval_episodes: int | None = None, seeds: tuple[int, ...] | None = None, register: bool = True,
                   progress: Progress | None = None) -> tuple[TrainingRun, dict | None]:
    """TD3 online in the SUMO environment, in `ds`'s control zone and reading states through
    `ds`'s encoding (as the offline policies do), `steps` environment steps per seed."""
    from models.online import OnlineConfig
    from models.td3 import TD3, TD3Config
    from pipelines.simulation.gym_env import SpeedGuidanceEnv

    model = TD3(TD3Config(seeds=seeds or tuple(range(profile.train_seeds))), network_input(ds))
    n = steps or profile.td3_env_steps
    config = OnlineConfig(steps=n, start_steps=min(profile.td3_start_steps, n), log_every=max(1, n // 50))
    scenario = training_scenario(model, ds.manifest.get("site"))

    def env() -> SpeedGuidanceEnv:
        return SpeedGuidanceEnv(scenario=scenario, home=str(root.home))

    episodes = profile.train_eval_episodes if eval_episodes is None else eval_episodes
    run = train_online_run(model, env, config, _evaluator(root, ds, episodes), progress)
    return run, (_register(root, profile, ds, run, None) if register else None)


def study_name(ds: Dataset, profile: Profile) -> str:
    """One study per dataset and profile: trials of different data or sizes are not comparable."""
    return f"crr-{ds.dataset_id[:12]}-{profile.name}"


def study_path(root: DataRoot, name: str) -> str:
    """Where the study is (its journal file): what its lineage and the dashboard are given."""
    return StudyStore(root).location(name)


def tune_crr(root: DataRoot, profile: Profile, ds: Dataset, name: str, *, trials: int | None = None,
             callbacks: list | None = None):
    """The Optuna study of CRR on `ds` (continued up to `trials`, default the profile's)."""
    from models.tuning import TuningConfig, tune

    cfg = TuningConfig(trials=trials or profile.tune_trials, seeds=profile.train_seeds, epochs=profile.tune_epochs,
                       steps_per_epoch=profile.tune_steps_per_epoch)
    return tune(training_split(ds), cfg, StudyStore(root).storage(name), name,
                _evaluator(root, ds, profile.tune_eval_episodes), root, callbacks=callbacks)


def study_lineage(study, name: str, storage: str) -> dict:
    """What a version trained from a study's best trial records in its card."""
    return {"study": name, "storage": str(storage), "trial": study.best_trial.number, "value": study.best_value,
            "params": study.best_params}
