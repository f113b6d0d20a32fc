"""The training recipe, once: a dataset's training split → an algorithm and its config → training
with its SUMO evaluation curve → a registered version with lineage. The `learning` assets, `ilsg
train`, `ilsg tune` and the E3/E4 retraining all go through here, so a version is made the same
way wherever it is made.

Sizes come from the profile unless given (the CLI's options); the curve's episodes run in the
policy's own control zone (`pipelines.evaluation.training_episodes.curve_evaluator`).
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable

import polars as pl

from models import algorithm_class
from models.hardware import precision_for
from models.crr import CRR, CRRConfig
from models.data import from_transitions, network_input, training_split, with_rewards
from models.registry import Registry
from models.training import TrainingRun, epoch_sizes, train_offline, train_online_run
from pipelines import features as F
from pipelines.code_versions import module_code_version
from pipelines.drops.dataset import Dataset
from pipelines.evaluation.training_episodes import curve_evaluator, training_scenario
from pipelines.learning.studies import StudyStore
from pipelines.paths import DataRoot
from pipelines.profiles import Profile

Progress = Callable[[int, int, list[dict]], None]


@contextlib.contextmanager
def _evaluator(root: DataRoot, profile: Profile, ds: Dataset, episodes: int):
    """The curve's evaluation (None without episodes), its episodes in the profile's `eval_workers`
    processes, ended when the run is."""
    ev = curve_evaluator(episodes, home=str(root.home), site=ds.manifest.get("site"),
                         workers=profile.eval_workers) if episodes else None
    try:
        yield ev
    finally:
        if ev is not None:
            ev.close()


def training_code() -> str:
    """The version of the code a trained version depends on: this recipe and everything it reaches
    (the algorithms, the dataset's tensors, the MDP that built the transitions; the curve's SUMO
    code too, which can only over-count). A card records it; `Registry.find_trained` matches it."""
    return module_code_version(__name__)


def _register(root: DataRoot, profile: Profile, ds: Dataset, run: TrainingRun, optuna: dict | None,
              training: dict | None = None) -> dict:
    return Registry(root).register(run.model, dataset_manifest=ds.manifest, history=run.history, profile=profile.name,
                                   optuna=optuna, evaluation_curve=run.evaluation_curve,
                                   evaluation=run.card_evaluation(), training=training, training_code=training_code())


def offline_version(root: DataRoot, profile: Profile, ds: Dataset, algo: str, *, params: dict | None = None,
                    optuna: dict | None = None, steps: int | None = None, epochs: int | None = None,
                    eval_episodes: int | None = None, seeds: tuple[int, ...] | None = None,
                    register: bool = True, progress: Progress | None = None,
                    precision: str | None = None, workers: int | None = None) -> tuple[TrainingRun, dict | None]:
    """Train an offline algorithm (crr, bc, bcq) on `ds`'s training split with `params` over its
    config's defaults, in `precision` (default `models.hardware.default_precision()` where the
    algorithm has it); register it unless `register` is False. Returns the run and the card.
    With `workers` > 1 (default the profile's `train_workers`) the seeds train in that many parts
    side by side (`seed_parts`), each in its own process with its own curve episodes, joined
    into one ensemble afterwards (`Algorithm.join_members`): the same version either way."""
    data = training_split(ds)
    cls = algorithm_class(algo)
    seeds = seeds or tuple(range(profile.train_seeds))
    precision = precision_for(cls, precision)
    episodes = profile.train_eval_episodes if eval_episodes is None else eval_episodes
    steps, epochs = steps or profile.train_steps, epochs or profile.train_epochs
    parts = seed_parts(seeds, workers or profile.train_workers)
    training = None
    if len(parts) > 1:
        run, training = _in_parts(root, profile, ds, cls, params or {}, parts, precision, steps, epochs, episodes,
                                  progress, data=data)
    else:
        model = cls(cls.config_class(seeds=seeds, **(params or {})), data.inputs, precision=precision)
        with _evaluator(root, profile, ds, episodes) as evaluate:
            run = train_offline(model, data, steps, epochs, evaluate, progress)
    return run, (_register(root, profile, ds, run, optuna, training) if register else None)


def _runs(items, n: int) -> list:
    """`items` cut into `n` contiguous runs of near-equal length (the first ones one longer), in order."""
    size, extra = divmod(len(items), n)
    starts = [k * size + min(k, extra) for k in range(n + 1)]
    return [items[a:b] for a, b in zip(starts, starts[1:])]


def seed_parts(seeds: tuple[int, ...], workers: int) -> list[tuple[int, ...]]:
    """The seeds in min(workers, seeds) near-equal runs, in order: (0, 1, 2, 3, 4), 2 → (0, 1, 2), (3, 4)."""
    return _runs(tuple(seeds), max(1, min(workers, len(seeds))))


def _in_parts(root: DataRoot, profile: Profile, ds: Dataset, cls, params: dict, parts: list[tuple[int, ...]],
              precision: str, steps: int, epochs: int, episodes: int, progress: Progress | None, data=None,
              online: dict | None = None) -> tuple[TrainingRun, dict]:
    """One training's seeds in `parts`, each in a worker process with its curve episodes there (the
    profile's evaluation workers shared among the parts), joined into one ensemble and one run:
    offline on `data`, or online (`online`: `EnsembleJob.online`)."""
    from pipelines.learning.ensemble_pool import EnsembleJob, train_ensembles

    curve = {"episodes": episodes, "home": str(root.home), "site": ds.manifest.get("site"),
             "workers": max(1, profile.eval_workers // len(parts))} if episodes else None
    inputs = network_input(ds) if data is None else data.inputs
    jobs = [(EnsembleJob(cls.name, cls.config_class(seeds=part, **params), inputs, precision, steps, epochs=epochs,
                         curve=curve, online=online), data) for part in parts]
    offsets = [sum(len(p) for p in parts[:k]) for k in range(len(parts))]
    epochs_seen: dict[int, dict[int, list[dict]]] = {}

    def renumbered(i: int, rows: list[dict]) -> list[dict]:
        return [{**r, "member": r["member"] + offsets[i]} for r in rows]

    def epoch_done(i: int, epoch: int, n: int, rows: list[dict]) -> None:
        # The epoch's rows as the one ensemble numbers its members; reported once every part has it.
        epochs_seen.setdefault(epoch, {})[i] = renumbered(i, rows)
        if len(epochs_seen[epoch]) == len(parts) and progress:
            progress(epoch, n, [r for k in sorted(epochs_seen[epoch]) for r in epochs_seen[epoch][k]])

    trained = train_ensembles(jobs, len(parts), epoch_done=epoch_done)
    model = cls.join_members([t.model for t in trained])
    members = [len(p) for p in parts]
    history = [{k: (v if k == "step" else sum(m * h[k] for m, h in zip(members, hs)) / sum(members))
                for k, v in hs[0].items()} for hs in zip(*(t.history for t in trained))]
    curve_rows = sorted((r for i, t in enumerate(trained) for r in renumbered(i, t.evaluation_curve)),
                        key=lambda r: (r["epoch"], r["member"]))
    run = TrainingRun(model, history=history, evaluation_curve=curve_rows,
                      online_episodes=[r for i, t in enumerate(trained) for r in renumbered(i, t.online_episodes)],
                      online_config=trained[0].online_config)
    return run, {"parts": [{"seeds": list(p), **t.timing()} for p, t in zip(parts, trained)], "workers": len(parts)}


def online_version(root: DataRoot, profile: Profile, ds: Dataset, *, steps: int | None = None,
                   eval_episodes: int | None = None, seeds: tuple[int, ...] | None = None, register: bool = True,
                   progress: Progress | None = None, precision: str | None = None, params: dict | None = None,
                   workers: int | None = None) -> tuple[TrainingRun, dict | None]:
    """TD3 online in the SUMO environment, in `ds`'s control zone and reading states through
    `ds`'s encoding (as the offline policies do), `steps` environment steps per seed, with `params`
    over `TD3Config`'s defaults (Table 3). With
    `workers` > 1 (default the profile's `train_workers`) the seeds train in that many parts
    (`seed_parts`), each in its own process with its own environment, joined afterwards. Unlike an
    offline training, this is not the one-process model: an online ensemble's members wait for its
    slowest one (`models.online`), so a member's updates fall elsewhere in its episodes. The run is
    deterministic for its seeds and parts, and the card's `training.parts` says which."""
    from models.online import OnlineConfig
    from models.td3 import TD3, TD3Config
    from pipelines.simulation.gym_env import SpeedGuidanceEnv

    seeds = seeds or tuple(range(profile.train_seeds))
    inputs, precision = network_input(ds), precision_for(TD3, precision)
    n = steps or profile.td3_env_steps
    config = OnlineConfig(steps=n, start_steps=min(profile.td3_start_steps, n), log_every=max(1, n // 50))
    scenario = training_scenario(inputs, ds.manifest.get("site"))
    episodes = profile.train_eval_episodes if eval_episodes is None else eval_episodes
    parts, training = seed_parts(seeds, workers or profile.train_workers), None
    if len(parts) > 1:
        run, training = _in_parts(root, profile, ds, TD3, params or {}, parts, precision, n, 1, episodes, progress,
                                  online={"config": config.as_dict(), "scenario": scenario, "home": str(root.home)})
    else:
        model = TD3(TD3Config(seeds=seeds, **(params or {})), inputs, precision=precision)

        def env() -> SpeedGuidanceEnv:
            return SpeedGuidanceEnv(scenario=scenario, home=str(root.home))

        with _evaluator(root, profile, ds, episodes) as evaluate:
            run = train_online_run(model, env, config, evaluate, progress)
    return run, (_register(root, profile, ds, run, None, training) if register else None)


def study_name(ds: Dataset, profile: Profile) -> str:
    """One study per dataset and profile: trials of different data or sizes are not comparable."""
    return f"crr-{ds.dataset_id[:12]}-{profile.name}"


def study_path(root: DataRoot, name: str) -> str:
    """Where the study is (its journal file): what its lineage and the dashboard are given."""
    return StudyStore(root).location(name)


def tune_crr(root: DataRoot, profile: Profile, ds: Dataset, name: str, *, trials: int | None = None,
             callbacks: list | None = None, workers: int | None = None, ready: Callable[[], None] | None = None):
    """The Optuna study of CRR on `ds` (continued up to `trials`, default the profile's), in `workers`
    processes (default the profile's `tune_workers`) sharing the study's storage
    (`pipelines.learning.workers`), one torch thread each; `callbacks` see every trial.
    Another process (a worker, or `ilsg tune` on another machine) may take the study's last trials:
    this one then runs the trials it got and returns the study as it is."""
    from models.tuning import TuningConfig, tune
    from pipelines.learning.workers import in_workers

    n = trials or profile.tune_trials
    workers = workers or profile.tune_workers
    if workers > 1:
        return in_workers(root, name, workers, tune_crr, (root, profile, ds, name), {"trials": n, "workers": 1},
                          callbacks)
    cfg = TuningConfig(trials=n, seeds=profile.tune_seeds, epochs=profile.tune_epochs,
                       steps_per_epoch=profile.tune_steps_per_epoch, generation=profile.tune_generation,
                       min_epochs=profile.tune_min_epochs, reduction_factor=profile.tune_reduction_factor)
    store = StudyStore(root)
    with _evaluator(root, profile, ds, profile.tune_eval_episodes) as evaluate:
        return tune(training_split(ds), cfg, store.storage(name, trials=n), name, evaluate, root,
                    callbacks=callbacks, precision=precision_for(CRR), ready=ready)


def study_lineage(study, name: str, storage: str) -> dict:
    """What a version trained from a study's best trial records in its card. The best trial is read
    once: other tuners of a shared study may finish a better one between two reads, and the card
    would name one trial and train with another's settings. Raises ValueError with no completed trial."""
    best = study.best_trial
    return {"study": name, "storage": str(storage), "trial": best.number, "value": best.value,
            "params": best.params, "schedule": study.user_attrs.get("schedule")}


#: The most members one variant ensemble holds; more variants train as several ensembles. Past about
#: 25 members a step's activations leave this CPU's caches and each member's step gets slower (bf16
#: seed-steps/s: 16 → 178, 25 → 210, 40 → 180, 80 → 150; `ilsg bench train --seeds N`), so E4's 16
#: cells × 5 seeds train as four ensembles of 20 (README "Benchmarks", the paper profile).
VARIANT_ENSEMBLE_MEMBERS = 25
#: Times a variant ensemble reports its steps while it trains (E4's ensembles train for about an
#: hour each on the paper profile). Its steps are that many chunks (`train_offline`'s epochs, no
#: curve), which trains as one run would (`Algorithm.fit`'s batch stream goes on across calls).
VARIANT_PROGRESS_REPORTS = 10


def variant_groups(names: list[str], seeds: tuple[int, ...], max_members: int = VARIANT_ENSEMBLE_MEMBERS,
                   workers: int = 1) -> list[list[tuple[str, tuple[int, ...]]]]:
    """The variants' members (each variant's seeds, variant after variant) cut into ensembles: as few
    as keep each at `max_members` members or fewer, but at least one per worker (while there are
    members) and, past that, a multiple of the workers, so that each worker trains as many; of
    near-equal size; each as [(variant, its seeds there)]. E4's 16 cells × 5 seeds are four
    ensembles of four whole cells, its 15 trained cells (the cell (1, 1) reused) four of 19 + 19 +
    19 + 18 (three of 25 would leave one worker idle a third of the time); E3's 5 × 5 on two workers
    are 13 + 12, the third ablation's seeds 3 + 2 in the two (whole variants would be 15 + 10). A
    member trains the same whatever ensemble it is in, so a variant split over two is joined from
    both (`Algorithm.join_members`)."""
    members = [(n, s) for n in names for s in seeds]
    n = max(1, -(-len(members) // max_members), min(workers, len(members)))
    if workers > 1 and n > workers:
        n = min(len(members), -(-n // workers) * workers)
    runs = _runs(members, n)
    return [[(n, tuple(s for m, s in run if m == n)) for n in dict.fromkeys(m for m, _ in run)] for run in runs]


def offline_variants(root: DataRoot, profile: Profile, datasets: dict[str, Dataset], *, params: dict | None = None,
                     optuna: dict | None = None, steps: int | None = None, seeds: tuple[int, ...] | None = None,
                     progress: Progress | None = None, precision: str | None = None,
                     max_members: int = VARIANT_ENSEMBLE_MEMBERS, workers: int | None = None,
                     log: Callable[[str], None] | None = None) -> dict[str, dict]:
    """One CRR per variant dataset (E3's ablations, E4's reward weights), trained as ensembles of
    variants × seeds (`variant_groups`), the ensembles side by side in `workers` processes (default
    the profile's `train_workers`; `pipelines.learning.ensemble_pool`): the variants' datasets
    must hold the same training transitions and differ only in the state features they keep and
    their reward, so each variant's members read their own features (`member_inputs`) and their own
    reward (`member_rewards`) from the widest one's tensors — exactly what training on the variant's
    own dataset would do (tests/models/test_member_ensembles). Each variant is registered as its own
    version with its own dataset; `progress(k, n, [])` as the k-th of n ensembles ends, and `log`
    hears each ensemble's steps as it trains (`VARIANT_PROGRESS_REPORTS` times). A variant
    already trained to the same spec (`Registry.find_trained`: its dataset, hyperparameters, seeds,
    steps, precision and training code) is that version, not trained again: E4's weight cell (1, 1)
    is E3's full model, and on the paper profile both are the champion's own training; its card
    comes back with `reused` True. Returns name → card."""
    from pipelines.learning.ensemble_pool import EnsembleJob, train_ensembles

    seeds = seeds or tuple(range(profile.train_seeds))
    steps = steps or profile.train_steps
    precision = precision_for(CRR, precision)
    registry, code = Registry(root), training_code()
    spec = CRRConfig(seeds=seeds, **(params or {})).as_dict()
    reused = {n: {**card, "reused": True} for n, ds in datasets.items()
              if (card := registry.find_trained("crr", dataset_id=ds.dataset_id,
                                                dataset_content=ds.manifest.get("content_hash"), hyperparameters=spec,
                                                steps=steps, precision=precision, training_code=code)) is not None}
    say = log or (lambda message: None)
    for n, card in reused.items():
        say(f"variant {n}: already trained to this spec as {card['version']} (same dataset, hyperparameters, "
            f"seeds, {steps:,} steps, {precision}, training code {code}, this kind of machine): not trained again")
    if len(reused) == len(datasets):
        return reused
    names = [n for n in datasets if n not in reused]
    # The widest of all (a reused full model's dataset holds the features of every ablation).
    widest = max(datasets, key=lambda n: len(datasets[n].manifest["state_features"]))
    train = {n: datasets[n].transitions.filter(pl.col("split") == "train") for n in {*names, widest}}
    key = train[widest].select("episode_id", "step", "a", "terminal")
    for n in names:
        features = datasets[n].manifest["state_features"]
        missing = sorted(set(features) - set(datasets[widest].manifest["state_features"]))
        if missing:
            raise ValueError(f"variant {n} reads {missing}, which variant {widest} does not: no ensemble holds both")
        same = [*features, *(f + F.NEXT_SUFFIX for f in features)]
        if not (train[n].select(key.columns).equals(key) and train[n].select(same).equals(train[widest].select(same))):
            raise ValueError(f"variant {n}'s training transitions are not variant {widest}'s: train them apart")
    base = from_transitions(train[widest], network_input(datasets[widest]))
    encodings = {n: network_input(datasets[n]) for n in names}
    for n, enc in encodings.items():
        base.inputs.rows_of(enc)  # the variant's own encoding is the widest one's restricted to its features
    workers = workers or profile.train_workers
    groups = variant_groups(names, seeds, max_members, workers)
    say(f"training {len(names)} variant(s), {len(names) * len(seeds)} members, as {len(groups)} ensemble(s) "
        f"({', '.join(str(sum(len(own) for _, own in g)) for g in groups)} members) in {workers} worker "
        f"process(es) for {steps:,} steps")
    jobs = []
    for group in groups:
        members = [(k, s) for k, (_, own) in enumerate(group) for s in own]
        job = EnsembleJob("crr", CRRConfig(seeds=tuple(s for _, s in members), **(params or {})), base.inputs,
                          precision, steps, epochs=VARIANT_PROGRESS_REPORTS,
                          member_inputs=tuple(base.inputs.subset(encodings[group[k][0]].features) for k, _ in members),
                          member_rewards=tuple(k for k, _ in members))
        jobs.append((job, with_rewards(base, [train[n]["r"].to_numpy() for n, _ in group])))
    finished = []

    def done(i: int, trained) -> None:
        finished.append(i)
        if progress:
            progress(len(finished), len(jobs), [])

    def stepped(i: int, epoch: int, epochs: int, rows: list[dict]) -> None:
        if epoch < epochs:  # the last one is `done`'s
            say(f"ensemble {i + 1} of {len(jobs)} ({len(jobs[i][0].config.seeds)} members): "
                f"{sum(epoch_sizes(steps, epochs)[:epoch]):,} of {steps:,} steps")

    trained = train_ensembles(jobs, workers, done, stepped)
    pieces: dict[str, list[tuple[int, CRR]]] = {n: [] for n in names}  # variant → (ensemble, its members there)
    for i, (group, ensemble) in enumerate(zip(groups, trained)):
        start = 0
        for n, own in group:
            pieces[n].append((i, ensemble.model.member_model(list(range(start, start + len(own))))))
            start += len(own)
    cards = {}
    for n in names:
        own = CRR.join_members([m for _, m in pieces[n]]) if len(pieces[n]) > 1 else pieces[n][0][1]
        run = TrainingRun(own, history=own.history_of_members())
        where = [{"variants": [v for v, _ in groups[i]], "members": trained[i].model.members,
                  "seeds": list(dict(groups[i])[n]), **trained[i].timing()} for i, _ in pieces[n]]
        cards[n] = _register(root, profile, datasets[n], run, optuna,
                             training={"ensembles": where, "groups": len(groups), "workers": workers})
    return {n: reused.get(n) or cards[n] for n in datasets}
