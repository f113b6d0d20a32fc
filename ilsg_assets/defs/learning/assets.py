"""Tuning and training: CRR tuned with Optuna then trained, and the baselines BC, BCQ (offline)
and TD3 (online in SUMO). Each policy asset registers a version with its lineage and passes
{version, …} on to the experiments; CRR's version becomes the champion only through the gate."""


import dagster as dg

from ilsg_assets.defs.automation import CHAIN
from ilsg_assets.defs.mdp.assets import MDP_DATASET
from ilsg_assets.defs.resources import IlsgResource
from pipelines.dataset import read_dataset

GROUP = "learning"


def _training_metadata(context, card: dict, root) -> dict:
    """The card and the training-curve figure (Fig. 5), saved beside the reports too."""
    from pipelines.figures import markdown_image
    from pipelines.reports import report_training

    meta = {"version": card["version"], "sha256": card["sha256"], "dataset_id": card["dataset_id"],
            "steps": card["steps"], "seeds": str(card["seeds"]),
            "card": dg.MetadataValue.json({k: v for k, v in card.items()
                                           if k not in ("training_curve", "evaluation_curve")})}
    try:
        section = report_training([card], root.reports / "training" / card["version"])
    except Exception as e:  # a figure must never lose a trained model
        context.log.warning(f"training figure for {card['version']} failed: {e}")
        return meta
    for name, path in section.figures.items():
        meta[f"figure_{name}"] = dg.MetadataValue.md(markdown_image(path.read_bytes(), name))
        meta[f"figure_{name}_path"] = dg.MetadataValue.path(str(path))
    curve = card.get("evaluation_curve") or []
    if curve:
        last = [r for r in curve if r["epoch"] == curve[-1]["epoch"]]
        for k in ("return", "reached_share", "travel_time_mean"):
            values = [r[k] for r in last if r.get(k) is not None]
            if values:
                meta[f"final_{k}"] = round(sum(values) / len(values), 3)
    return meta


def _curve_summary(rows: list[dict]) -> str:
    """An epoch's SUMO evaluation in a log line: return, reached share, zone travel time (member means)."""
    if not rows:
        return "no SUMO evaluation"

    def mean(k):
        v = [r[k] for r in rows if r.get(k) is not None]
        return sum(v) / len(v) if v else float("nan")

    return (f"SUMO return {mean('return'):.2f}, reached {100 * mean('reached_share'):.0f} %, "
            f"zone travel time {mean('travel_time_mean'):.1f} s")


def _train_offline(context, ilsg: IlsgResource, algo: str, params: dict | None = None,
                   optuna: dict | None = None) -> dg.Output:
    from models import algorithm_class
    from models.data import training_split
    from models.registry import Registry
    from models.training import train_offline

    root, prof = ilsg.root(), ilsg.get_profile()
    ds = read_dataset(root)
    data = training_split(ds)
    cls = algorithm_class(algo)
    config = cls.config_class(seeds=tuple(range(prof.train_seeds)), **(params or {}))
    model = cls(config, data.inputs)
    context.log.info(f"{algo}: {prof.train_steps:,} steps x {len(config.seeds)} seeds on {data.n:,} transitions "
                     f"of dataset {ds.dataset_id}, {prof.train_epochs} epochs with SUMO evaluation")

    def progress(epoch, epochs, rows):
        context.log.info(f"{algo} epoch {epoch}/{epochs}: step {model.steps:,}, {_curve_summary(rows)}")

    run = train_offline(model, data, prof.train_steps, prof.train_epochs, prof.train_eval_episodes,
                        home=str(root.home), progress=progress)
    card = Registry(root).register(model, dataset_manifest=ds.manifest, history=run.history, profile=prof.name,
                                   optuna=optuna, evaluation_curve=run.evaluation_curve)
    context.log.info(f"registered {card['version']} ({card['sha256'][:12]})")
    value = {"version": card["version"], "algorithm": algo, "sha256": card["sha256"], "dataset_id": ds.dataset_id}
    return dg.Output(value, metadata=_training_metadata(context, card, root))


@dg.asset(deps=[MDP_DATASET], group_name=GROUP, kinds={"optuna", "pytorch"}, io_manager_key="json_io",
          automation_condition=CHAIN, pool="sumo")
def crr_tuning(context: dg.AssetExecutionContext, ilsg: IlsgResource) -> dg.Output:
    """Optuna over CRR's learning rates, batch size, γ and β; objective the mean SUMO return over seeds.
    One study per dataset, stored under `optuna/`: re-materializing continues it."""
    import optuna

    from models.data import training_split
    from models.tuning import TuningConfig, tune

    root, prof = ilsg.root(), ilsg.get_profile()
    ds = read_dataset(root)
    # One study per dataset and profile: trials of different sizes are not comparable.
    study_name = f"crr-{ds.dataset_id[:12]}-{prof.name}"
    storage = root.optuna / f"{study_name}.journal"
    cfg = TuningConfig(trials=prof.tune_trials, seeds=prof.train_seeds, epochs=prof.tune_epochs,
                       steps_per_epoch=prof.tune_steps_per_epoch, eval_episodes=prof.tune_eval_episodes)

    def log_trial(study: optuna.Study, trial: optuna.trial.FrozenTrial) -> None:
        done = sum(t.state.is_finished() for t in study.trials)
        context.log.info(f"trial {trial.number} {trial.state.name.lower()} value={trial.value} "
                         f"({done}/{cfg.trials}) params={trial.params}")

    study = tune(training_split(ds), cfg, storage, study_name, home=str(root.home), callbacks=[log_trial])
    if not any(t.state == optuna.trial.TrialState.COMPLETE for t in study.trials):
        states = sorted({t.state.name.lower() for t in study.trials})
        raise dg.Failure(f"study {study_name} ({storage}) has no completed trial among {len(study.trials)} "
                         f"({', '.join(states)}): nothing to train CRR from")
    best = study.best_trial
    rows = ["| trial | state | value | " + " | ".join(best.params) + " |", "|---" * (3 + len(best.params)) + "|"]
    for t in study.trials:
        vals = " | ".join(f"{t.params.get(k, ''):.4g}" if isinstance(t.params.get(k), float) else str(t.params.get(k, ""))
                          for k in best.params)
        rows.append(f"| {t.number} | {t.state.name.lower()} | {t.value if t.value is None else round(t.value, 3)} | {vals} |")
    value = {"study": study_name, "storage": str(storage), "trial": best.number, "value": best.value,
             "params": best.params, "dataset_id": ds.dataset_id, "trials": len(study.trials)}
    return dg.Output(value, metadata={
        "study": study_name, "best_trial": best.number, "best_value": round(best.value, 4),
        "best_params": dg.MetadataValue.json(best.params), "trials": len(study.trials),
        "trial_table": dg.MetadataValue.md("\n".join(rows)),
        "storage": dg.MetadataValue.path(str(storage)),
        "dashboard": f"optuna-dashboard {storage}",
    })


@dg.asset(deps=[MDP_DATASET], group_name=GROUP, kinds={"pytorch"}, io_manager_key="json_io",
          automation_condition=CHAIN, pool="sumo")
def crr_policy(context: dg.AssetExecutionContext, ilsg: IlsgResource, crr_tuning: dict) -> dg.Output:
    """CRR trained with the study's best hyperparameters (Table 3 for the rest), registered with its
    Optuna trial in the lineage; the `champion_gate` check decides whether it becomes the champion."""
    optuna = {k: crr_tuning[k] for k in ("study", "storage", "trial", "value", "params")}
    return _train_offline(context, ilsg, "crr", crr_tuning["params"], optuna)


@dg.asset(deps=[MDP_DATASET], group_name=GROUP, kinds={"pytorch"}, io_manager_key="json_io",
          automation_condition=CHAIN, pool="sumo")
def bc_policy(context: dg.AssetExecutionContext, ilsg: IlsgResource) -> dg.Output:
    """Behaviour cloning of the drivers' actions (Table 3)."""
    return _train_offline(context, ilsg, "bc")


@dg.asset(deps=[MDP_DATASET], group_name=GROUP, kinds={"pytorch"}, io_manager_key="json_io",
          automation_condition=CHAIN, pool="sumo")
def bcq_policy(context: dg.AssetExecutionContext, ilsg: IlsgResource) -> dg.Output:
    """BCQ (Fujimoto et al. 2019) on the same dataset (Table 3)."""
    return _train_offline(context, ilsg, "bcq")


@dg.asset(deps=[MDP_DATASET], group_name=GROUP, kinds={"pytorch", "sumo"}, io_manager_key="json_io",
          automation_condition=CHAIN, pool="sumo")
def td3_policy(context: dg.AssetExecutionContext, ilsg: IlsgResource) -> dg.Output:
    """TD3 trained online in the SUMO environment (Table 3), states normalised like the dataset's."""
    from models.registry import Registry
    from models.training import train_td3_online

    root, prof = ilsg.root(), ilsg.get_profile()
    ds = read_dataset(root)
    context.log.info(f"td3: {prof.td3_env_steps:,} SUMO steps x {prof.train_seeds} seeds online "
                     f"({prof.td3_start_steps:,} random), then {prof.train_eval_episodes} evaluation episode(s) per seed")

    def progress(epoch, epochs, rows):
        context.log.info(f"td3 epoch {epoch}/{epochs}: {_curve_summary(rows)}")

    run = train_td3_online(ds, prof, home=str(root.home), progress=progress)
    card = Registry(root).register(run.model, dataset_manifest=ds.manifest, history=run.history, profile=prof.name,
                                   evaluation_curve=run.evaluation_curve,
                                   evaluation=run.card_evaluation())
    context.log.info(f"registered {card['version']} ({card['sha256'][:12]})")
    value = {"version": card["version"], "algorithm": "td3", "sha256": card["sha256"], "dataset_id": ds.dataset_id}
    return dg.Output(value, metadata=_training_metadata(context, card, root))
