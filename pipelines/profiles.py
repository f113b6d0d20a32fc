"""Run profiles: one object holds every size a run uses, so a run's scale is one name in its lineage.

`smoke` is for tests (seconds), `quick` is the default main job (minutes on a 2-core laptop),
`paper` is the paper's scale. Choose with `--profile` or `ILSG_PROFILE`.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass

DEFAULT_PROFILE = "quick"


@dataclass(frozen=True)
class Profile:
    """Every size of a run. Later stages add their fields here, never as module constants."""

    name: str
    #: Minutes of synthetic drone recording generated when `landing/` is empty.
    synth_minutes: float
    #: Seed of that synthetic drop (same seed, byte-identical drop).
    synth_seed: int
    #: Simulated seconds of one SUMO evaluation episode, and the warm-up excluded from its metrics.
    eval_duration_s: float
    eval_warmup_s: float
    #: Seeds per evaluated scenario.
    eval_seeds: int
    #: Worker processes for SUMO episodes (libsumo holds one simulation per process).
    eval_workers: int
    #: Gradient steps of one training run (paper: 250 epochs x 200 steps), and seeds trained together.
    train_steps: int
    train_seeds: int
    #: Optuna: trials, epochs × steps per epoch of each trial, SUMO episodes per evaluation
    #: (paper: 100 trials of 5 seeds; seeds per trial are `train_seeds`).
    tune_trials: int
    tune_epochs: int
    tune_steps_per_epoch: int
    tune_eval_episodes: int

    def as_dict(self) -> dict[str, object]:
        return dataclasses.asdict(self)


PROFILES: dict[str, Profile] = {
    "smoke": Profile(name="smoke", synth_minutes=2.0, synth_seed=7,
                     eval_duration_s=240.0, eval_warmup_s=60.0, eval_seeds=1, eval_workers=1,
                     train_steps=50, train_seeds=1,
                     tune_trials=2, tune_epochs=1, tune_steps_per_epoch=10, tune_eval_episodes=1),
    "quick": Profile(name="quick", synth_minutes=10.0, synth_seed=7,
                     eval_duration_s=600.0, eval_warmup_s=120.0, eval_seeds=2, eval_workers=2,
                     train_steps=2000, train_seeds=2,
                     tune_trials=4, tune_epochs=2, tune_steps_per_epoch=200, tune_eval_episodes=1),
    "paper": Profile(name="paper", synth_minutes=60.0, synth_seed=7,
                     eval_duration_s=3600.0, eval_warmup_s=300.0, eval_seeds=5, eval_workers=2,
                     train_steps=50_000, train_seeds=5,
                     tune_trials=100, tune_epochs=250, tune_steps_per_epoch=200, tune_eval_episodes=3),
}


def get_profile(name: str | None = None) -> Profile:
    """The named profile, else `$ILSG_PROFILE`, else `quick`; an unknown name is an error listing the known ones."""
    chosen = name or os.environ.get("ILSG_PROFILE") or DEFAULT_PROFILE
    try:
        return PROFILES[chosen]
    except KeyError:
        known = ", ".join(sorted(PROFILES))
        raise ValueError(f"unknown profile {chosen!r}; known profiles: {known}") from None
