"""A training run as the paper trains (Fig. 5): epochs of gradient steps, each followed by an
evaluation of every ensemble member, so that every registered version carries its own curve.

The evaluation is a callable passed in (`Evaluate`): this package never starts a simulation. The
SUMO side gives it (`pipelines.evaluation.training_episodes.curve_evaluator`: short episodes in the
policy's control zone — average return, TTC, jerk, reached share, zone travel time).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

from models.data import TensorData

#: model → one row per ensemble member: {member, return, ttc_mean, jerk_mean, reached_share, travel_time_mean}.
Evaluate = Callable[[object], list[dict]]
#: The fields of an evaluation row kept in a card's curve (beside epoch, step, member, seed).
EVALUATION_FIELDS = ("return", "ttc_mean", "jerk_mean", "reached_share", "travel_time_mean")


@dataclass
class TrainingRun:
    model: object
    #: The losses logged during the gradient steps (`Algorithm.fit`'s history).
    history: list[dict] = field(default_factory=list)
    #: Per epoch and ensemble member: {epoch, step, member, seed, *EVALUATION_FIELDS}.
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


def evaluation_rows(model, epoch: int, evals: list[dict]) -> list[dict]:
    return [{"epoch": epoch, "step": model.steps, "member": e["member"], "seed": model.config.seeds[e["member"]],
             **{k: e.get(k) for k in EVALUATION_FIELDS}} for e in evals]


def train_offline(model, data: TensorData, steps: int, epochs: int, evaluate: Evaluate | None = None,
                  progress: Callable[[int, int, list[dict]], None] | None = None) -> TrainingRun:
    """Train `model` for `steps` gradient steps in `epochs` epochs, evaluating after each with
    `evaluate` (none when it is None). `progress(epoch, epochs, rows)` after each epoch."""
    run = TrainingRun(model)
    sizes = epoch_sizes(steps, epochs)
    log_every = max(1, steps // 100)
    for epoch, n in enumerate(sizes, 1):
        run.history += model.fit(data, n, log_every=log_every)
        rows = evaluation_rows(model, epoch, evaluate(model)) if evaluate else []
        run.evaluation_curve += rows
        if progress:
            progress(epoch, len(sizes), rows)
    return run


def train_online_run(model, env, config, evaluate: Evaluate | None = None,
                     progress: Callable[[int, int, list[dict]], None] | None = None) -> TrainingRun:
    """An online run (`models.online.train_online` with `config`, an `OnlineConfig`) in `env` (an
    environment or a function making one); its curve: the returns of its own training episodes
    (`online_episodes`) and one evaluation after training (`evaluation_curve`, epoch 1)."""
    from models.online import train_online

    online = train_online(model, env, **config.as_dict())
    run = TrainingRun(model, history=online.updates, online_episodes=online.episodes, online_config=config.as_dict())
    if evaluate:
        run.evaluation_curve = evaluation_rows(model, 1, evaluate(model))
    if progress:
        progress(1, 1, run.evaluation_curve)
    return run
