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
    #: Processes, one torch thread each, that train independent ensembles side by side (E3/E4's
    #: variant groups, `pipelines.learning.ensemble_pool`); and tuning workers on the study's
    #: storage by default (`pipelines.learning.workers`). One training alone keeps one thread: two
    #: threads beside a busy process collapse (`models.algorithm.TORCH_THREADS`).
    train_workers: int
    tune_workers: int
    #: Gradient steps of one training run (paper: 250 epochs x 200 steps), and seeds trained together.
    train_steps: int
    train_seeds: int
    #: Optuna: trials, epochs × steps per epoch of a trial never pruned, SUMO episodes per
    #: evaluation (paper: 100 trials, 250 × 200), seeds per trial during the search (the final
    #: retrain has `train_seeds`), trials asked at once and trained as one ensemble, and the
    #: successive-halving schedule: first rung (epochs) and reduction factor η (`models.tuning`).
    tune_trials: int
    tune_epochs: int
    tune_steps_per_epoch: int
    tune_eval_episodes: int
    tune_seeds: int
    tune_generation: int
    tune_min_epochs: int
    tune_reduction_factor: int
    #: Epochs of a training run (`train_steps` split evenly): after each, `train_eval_episodes`
    #: short SUMO episodes per seed give the training curve of the paper's Fig. 5.
    train_epochs: int
    train_eval_episodes: int
    #: TD3 (online): environment steps, the first `td3_start_steps` of them random actions.
    td3_env_steps: int
    td3_start_steps: int
    #: E2: market penetration rates × volume levels.
    mprs: tuple[float, ...]
    volumes: tuple[str, ...]
    #: E3/E4: gradient steps of each retrained CRR, and the grid of reward weights w1 × w2. Where
    #: the steps are `train_steps` (smoke, paper) the variant with the champion's own MDP (E3's full
    #: model, E4's cell (1, 1)) is the champion's version, not trained again (`Registry.find_trained`).
    ablation_train_steps: int
    reward_weights: tuple[float, ...]
    #: E5: sweeps of V2X delay (decision steps), packet loss (probability) and sensor noise (m, m/s),
    #: beside the paper's V2V and V2I loss.
    delay_sweep: tuple[int, ...]
    packet_loss_sweep: tuple[float, ...]
    noise_sweep: tuple[float, ...]
    #: E6: decisions timed per method (the paper: 10,000).
    decision_samples: int

    def as_dict(self) -> dict[str, object]:
        return dataclasses.asdict(self)


PROFILES: dict[str, Profile] = {
    "smoke": Profile(name="smoke", synth_minutes=2.0, synth_seed=7,
                     eval_duration_s=240.0, eval_warmup_s=60.0, eval_seeds=1, eval_workers=1,
                     train_workers=1, tune_workers=1,
                     train_steps=50, train_seeds=1,
                     tune_trials=2, tune_epochs=1, tune_steps_per_epoch=10, tune_eval_episodes=1,
                     tune_seeds=1, tune_generation=2, tune_min_epochs=1, tune_reduction_factor=3,
                     train_epochs=1, train_eval_episodes=1, td3_env_steps=60, td3_start_steps=30,
                     mprs=(0.0, 1.0), volumes=("medium",), ablation_train_steps=50, reward_weights=(1.0,),
                     delay_sweep=(2,), packet_loss_sweep=(0.2,), noise_sweep=(0.5,), decision_samples=200),
    "quick": Profile(name="quick", synth_minutes=10.0, synth_seed=7,
                     eval_duration_s=600.0, eval_warmup_s=120.0, eval_seeds=2, eval_workers=2,
                     train_workers=2, tune_workers=1,
                     train_steps=1500, train_seeds=2,
                     tune_trials=4, tune_epochs=2, tune_steps_per_epoch=200, tune_eval_episodes=1,
                     tune_seeds=2, tune_generation=4, tune_min_epochs=1, tune_reduction_factor=3,
                     train_epochs=3, train_eval_episodes=1, td3_env_steps=1500, td3_start_steps=500,
                     mprs=(0.0, 0.5, 1.0), volumes=("low", "high"), ablation_train_steps=600,
                     reward_weights=(0.5, 1.0), delay_sweep=(2,), packet_loss_sweep=(0.2,), noise_sweep=(0.5,),
                     decision_samples=2000),
    "paper": Profile(name="paper", synth_minutes=60.0, synth_seed=7,
                     eval_duration_s=3600.0, eval_warmup_s=300.0, eval_seeds=5, eval_workers=2,
                     train_workers=2, tune_workers=2,
                     train_steps=50_000, train_seeds=5,
                     tune_trials=100, tune_epochs=250, tune_steps_per_epoch=200, tune_eval_episodes=3,
                     tune_seeds=2, tune_generation=16, tune_min_epochs=10, tune_reduction_factor=3,
                     train_epochs=250, train_eval_episodes=3, td3_env_steps=50_000, td3_start_steps=5_000,
                     mprs=(0.0, 0.25, 0.5, 0.75, 1.0), volumes=("low", "medium", "high"),
                     ablation_train_steps=50_000, reward_weights=(0.25, 0.5, 1.0, 2.0),
                     delay_sweep=(1, 2, 4), packet_loss_sweep=(0.1, 0.3, 0.5), noise_sweep=(0.25, 0.5, 1.0),
                     decision_samples=10_000),
}


def get_profile(name: str | None = None) -> Profile:
    """The named profile, else `$ILSG_PROFILE`, else `quick`; an unknown name is an error listing the known ones."""
    chosen = name or os.environ.get("ILSG_PROFILE") or DEFAULT_PROFILE
    try:
        return PROFILES[chosen]
    except KeyError:
        known = ", ".join(sorted(PROFILES))
        raise ValueError(f"unknown profile {chosen!r}; known profiles: {known}") from None
