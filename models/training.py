"""One offline training run as the paper trains (Fig. 5): epochs of gradient steps on the
dataset's training split, each followed by short SUMO episodes per seed — average return, TTC
and jerk — so that every registered version carries its own training curve."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

from models.data import TensorData
from models.evaluate import policy_returns


@dataclass
class TrainingRun:
    model: object
    #: The losses logged during the gradient steps (`Algorithm.fit`'s history).
    history: list[dict] = field(default_factory=list)
    #: Per epoch and ensemble member: {epoch, step, member, seed, return, ttc_mean, jerk_mean,
    #: reached_share, travel_time_mean} (`models.evaluate.policy_returns`).
    evaluation_curve: list[dict] = field(default_factory=list)
    #: Online training only: {member, seed, episode, return, length, env_steps, terminated} per episode.
    online_episodes: list[dict] = field(default_factory=list)
    #: Online training only: the loop's settings (`models.online.OnlineConfig`), kept in the card.
    online_config: dict | None = None

    def card_evaluation(self) -> dict | None:
        """What the card's `evaluation` keeps beside the curves: the online loop and its episodes."""
        if self.online_config is None:
            return None
        return {"online_config": self.online_config, "online_episodes": self.online_episodes}


def epoch_sizes(steps: int, epochs: int) -> list[int]:
    """`steps` split into `epochs` near-equal chunks (the last ones one step shorter)."""
    epochs = max(1, min(epochs, steps))
    base, extra = divmod(steps, epochs)
    return [base + (1 if i < extra else 0) for i in range(epochs)]


EVALUATION_FIELDS = ("return", "ttc_mean", "jerk_mean", "reached_share", "travel_time_mean")


def evaluation_rows(model, epoch: int, evals: list[dict]) -> list[dict]:
    return [{"epoch": epoch, "step": model.steps, "member": e["member"], "seed": model.config.seeds[e["member"]],
             **{k: e[k] for k in EVALUATION_FIELDS}} for e in evals]


def train_offline(model, data: TensorData, steps: int, epochs: int, eval_episodes: int, eval_seed: int = 123,
                  home: str | None = None,
                  progress: Callable[[int, int, list[dict]], None] | None = None) -> TrainingRun:
    """Train `model` for `steps` gradient steps in `epochs` epochs, evaluating in SUMO after each
    (no evaluation when `eval_episodes` is 0). `progress(epoch, epochs, rows)` after each epoch."""
    run = TrainingRun(model)
    sizes = epoch_sizes(steps, epochs)
    log_every = max(1, steps // 100)
    for epoch, n in enumerate(sizes, 1):
        run.history += model.fit(data, n, log_every=log_every)
        rows = evaluation_rows(model, epoch, policy_returns(model, eval_episodes, eval_seed, home=home)) \
            if eval_episodes else []
        run.evaluation_curve += rows
        if progress:
            progress(epoch, len(sizes), rows)
    return run


def train_td3_online(ds, profile, home: str | None = None,
                     progress: Callable[[int, int, list[dict]], None] | None = None,
                     seeds: tuple[int, ...] | None = None) -> TrainingRun:
    """TD3 online in the SUMO environment for `profile.td3_env_steps` steps per seed, in the dataset's
    control zone and reading states as the offline policies do (the dataset's encoding); its curve: the returns of its own training episodes (`online_episodes`) and
    the evaluation episodes after training (`evaluation_curve`, one epoch)."""
    from models.data import network_input
    from models.evaluate import training_scenario
    from models.online import OnlineConfig, train_online
    from models.td3 import TD3, TD3Config
    from pipelines.gym_env import SpeedGuidanceEnv

    model = TD3(TD3Config(seeds=seeds or tuple(range(profile.train_seeds))), network_input(ds))
    cfg = OnlineConfig(steps=profile.td3_env_steps, start_steps=profile.td3_start_steps,
                       log_every=max(1, profile.td3_env_steps // 50))
    scenario = training_scenario(model, ds.manifest.get("site"))  # the dataset's control zone
    online = train_online(model, lambda: SpeedGuidanceEnv(scenario=scenario, home=home), **cfg.as_dict())
    run = TrainingRun(model, history=online.updates, online_episodes=online.episodes, online_config=cfg.as_dict())
    if profile.train_eval_episodes:
        run.evaluation_curve = evaluation_rows(model, 1, policy_returns(model, profile.train_eval_episodes, 123,
                                                                        home=home))
    if progress:
        progress(1, 1, run.evaluation_curve)
    return run
