"""Tuning and training: CRR tuned with Optuna then trained, and the baselines BC, BCQ (offline)
and TD3 (online in SUMO), each a registered version with its lineage passed on as {version, …};
the champion, the gate's outcome, is an asset of its own that the experiments take as an input."""

import dagster as dg

from ilsg_assets.defs.automation import CHAIN
from ilsg_assets.defs.mdp.assets import MDP_DATASET
from ilsg_assets.defs.metadata import content_version, run_version, versioned_output
from ilsg_assets.defs.resources import IlsgResource
from pipelines.code_versions import module_code_version
from pipelines.drops.dataset import Dataset
from pipelines.learning import recipe

#: This group's assets' code version: what the UI compares to mark them unsynced.
CODE_VERSION = module_code_version(__name__)

GROUP = "learning"
DATASET = {"mdp_dataset": dg.AssetIn(MDP_DATASET)}


def _curve_summary(rows: list[dict]) -> str:
    """An epoch's SUMO evaluation in a log line: return, reached share, zone travel time (member means)."""
    if not rows:
        return "no SUMO evaluation"

    def mean(k):
        v = [r[k] for r in rows if r.get(k) is not None]
        return sum(v) / len(v) if v else float("nan")

    return (f"SUMO return {mean('return'):.2f}, reached {100 * mean('reached_share'):.0f} %, "
            f"zone travel time {mean('travel_time_mean'):.1f} s")


def _progress(context, algo: str):
    def progress(epoch: int, epochs: int, rows: list[dict]) -> None:
        context.log.info(f"{algo} epoch {epoch}/{epochs}: {_curve_summary(rows)}")

    return progress


def _training_metadata(context, card: dict, root) -> dict:
    """The card, the last epoch's evaluation and the training-curve figure (Fig. 5), saved beside the reports."""
    from pipelines.reports import report_training
    from pipelines.reports.plots import markdown_image

    meta = {"version": card["version"], "sha256": card["sha256"], "dataset_id": card["dataset_id"],
            "steps": card["steps"], "seeds": str(card["seeds"]),
            "card": dg.MetadataValue.json({k: v for k, v in card.items() if k not in ("training_curve", "evaluation_curve")})}
    curve = card.get("evaluation_curve") or []
    last = [r for r in curve if r["epoch"] == curve[-1]["epoch"]] if curve else []
    for k in ("return", "reached_share", "travel_time_mean"):
        values = [r[k] for r in last if r.get(k) is not None]
        if values:
            meta[f"final_{k}"] = round(sum(values) / len(values), 3)
    try:
        section = report_training([card], root.reports / "training" / card["version"])
    except Exception as e:  # a figure must never lose a trained model
        context.log.warning(f"training figure for {card['version']} failed: {e}")
        return meta
    for name, path in section.figures.items():
        meta[f"figure_{name}"] = dg.MetadataValue.md(markdown_image(path.read_bytes(), name))
        meta[f"figure_{name}_path"] = dg.MetadataValue.path(str(path))
    return meta


def _version(context, ilsg: IlsgResource, ds: Dataset, algo: str, card: dict) -> dg.Output:
    context.log.info(f"registered {card['version']} ({card['sha256'][:12]})")
    value = {"version": card["version"], "algorithm": algo, "sha256": card["sha256"], "dataset_id": ds.dataset_id}
    return versioned_output(value, data_version=content_version(card["sha256"]),
                            metadata=_training_metadata(context, card, ilsg.root()))


def _offline(context, ilsg: IlsgResource, ds: Dataset, algo: str, params=None, optuna=None) -> dg.Output:
    prof = ilsg.get_profile()
    context.log.info(f"{algo}: {prof.train_steps:,} steps x {prof.train_seeds} seeds on dataset {ds.dataset_id}, "
                     f"{prof.train_epochs} epochs with SUMO evaluation in its control zone")
    _, card = recipe.offline_version(ilsg.root(), prof, ds, algo, params=params, optuna=optuna,
                                     progress=_progress(context, algo))
    return _version(context, ilsg, ds, algo, card)


def _pruning_table(study) -> str:
    """How the pruner spent the study's budget (`models.tuning.rung_survival`)."""
    from models.tuning import rung_survival

    spent = rung_survival(study)
    rows = ["| after epoch | trials evaluated | share of finished | share of the rung before |", "|---:|---:|---:|---:|"]
    rows += [f"| {r['epoch']} | {r['trials']} | {r['share']:.0%} | "
             f"{'' if r['of_previous'] is None else format(r['of_previous'], '.0%')} |" for r in spent["rungs"]]
    rows.append(f"\n{spent['epochs_per_trial']} epochs per finished trial"
                + (f" (the textbook 1/η per rung: {spent['textbook_epochs_per_trial']})"
                   if "textbook_epochs_per_trial" in spent else ""))
    return "\n".join(rows)


def _trial_table(study) -> str:
    best = study.best_trial
    rows = ["| trial | state | value | " + " | ".join(best.params) + " |", "|---" * (3 + len(best.params)) + "|"]
    for t in study.trials:
        vals = " | ".join(f"{t.params.get(k):.4g}" if isinstance(t.params.get(k), float) else str(t.params.get(k, ""))
                          for k in best.params)
        rows.append(f"| {t.number} | {t.state.name.lower()} | {t.value if t.value is None else round(t.value, 3)} | {vals} |")
    return "\n".join(rows)


class CrrTuningConfig(dg.Config):
    """How the study runs its trials."""

    #: Worker processes sharing the study's storage (pipelines/learning/workers.py), by default the
    #: profile's `tune_workers`; with PostgreSQL, `ilsg tune --study NAME` on other machines joins them.
    workers: int | None = None


@dg.asset(ins=DATASET, group_name=GROUP, code_version=CODE_VERSION, kinds={"optuna", "pytorch"},
          io_manager_key="json_io", automation_condition=CHAIN, pool="sumo")
def crr_tuning(context: dg.AssetExecutionContext, config: CrrTuningConfig, ilsg: IlsgResource,
               mdp_dataset: Dataset) -> dg.Output:
    """Optuna over CRR's learning rates, batch size, γ and β; objective the mean SUMO return over seeds.
    One study per dataset and profile, in `optuna/` (or PostgreSQL): re-materializing continues it."""
    import optuna

    from models.tuning import FINISHED

    root, prof = ilsg.root(), ilsg.get_profile()
    name = recipe.study_name(mdp_dataset, prof)

    def log_trial(study: optuna.Study, trial: optuna.trial.FrozenTrial) -> None:
        done = len(study.get_trials(deepcopy=False, states=FINISHED))  # not the failed ones a killed tuner left
        context.log.info(f"trial {trial.number} {trial.state.name.lower()} value={trial.value} "
                         f"({done}/{prof.tune_trials}) params={trial.params}")

    study = recipe.tune_crr(root, prof, mdp_dataset, name, callbacks=[log_trial], workers=config.workers)
    storage = recipe.study_path(root, name)
    if not any(t.state == optuna.trial.TrialState.COMPLETE for t in study.trials):
        raise dg.Failure(f"study {name} ({storage}) has no completed trial among {len(study.trials)}: "
                         "nothing to train CRR from")
    value = {**recipe.study_lineage(study, name, storage), "dataset_id": mdp_dataset.dataset_id,
             "trials": len(study.trials)}
    return versioned_output(value, data_version=run_version(context), metadata={
        "study": name, "best_trial": value["trial"], "best_value": round(value["value"], 4),
        "best_params": dg.MetadataValue.json(value["params"]), "trials": len(study.trials),
        "trial_table": dg.MetadataValue.md(_trial_table(study)), "pruning": dg.MetadataValue.md(_pruning_table(study)),
        "storage": dg.MetadataValue.path(str(storage)),
        "dashboard": f"ilsg dashboard --study {name}"})


@dg.asset(ins=DATASET, group_name=GROUP, code_version=CODE_VERSION, kinds={"pytorch"}, io_manager_key="json_io",
          automation_condition=CHAIN, pool="sumo")
def crr_policy(context: dg.AssetExecutionContext, ilsg: IlsgResource, mdp_dataset: Dataset,
               crr_tuning: dict) -> dg.Output:
    """CRR trained with the study's best hyperparameters (Table 3 for the rest), registered with its
    Optuna trial in the lineage; the `champion` asset decides whether it becomes the champion."""
    optuna = {k: crr_tuning[k] for k in ("study", "storage", "trial", "value", "params")}
    return _offline(context, ilsg, mdp_dataset, "crr", crr_tuning["params"], optuna)


@dg.asset(ins=DATASET, group_name=GROUP, code_version=CODE_VERSION, kinds={"pytorch"}, io_manager_key="json_io",
          automation_condition=CHAIN, pool="sumo")
def bc_policy(context: dg.AssetExecutionContext, ilsg: IlsgResource, mdp_dataset: Dataset) -> dg.Output:
    """Behaviour cloning of the drivers' actions (Table 3)."""
    return _offline(context, ilsg, mdp_dataset, "bc")


@dg.asset(ins=DATASET, group_name=GROUP, code_version=CODE_VERSION, kinds={"pytorch"}, io_manager_key="json_io",
          automation_condition=CHAIN, pool="sumo")
def bcq_policy(context: dg.AssetExecutionContext, ilsg: IlsgResource, mdp_dataset: Dataset) -> dg.Output:
    """BCQ (Fujimoto et al. 2019) on the same dataset (Table 3)."""
    return _offline(context, ilsg, mdp_dataset, "bcq")


@dg.asset(ins=DATASET, group_name=GROUP, code_version=CODE_VERSION, kinds={"pytorch", "sumo"}, io_manager_key="json_io",
          automation_condition=CHAIN, pool="sumo")
def td3_policy(context: dg.AssetExecutionContext, ilsg: IlsgResource, mdp_dataset: Dataset) -> dg.Output:
    """TD3 trained online in the SUMO environment (Table 3), in the dataset's control zone, reading
    states through the dataset's encoding."""
    prof = ilsg.get_profile()
    context.log.info(f"td3: {prof.td3_env_steps:,} SUMO steps x {prof.train_seeds} seeds online "
                     f"({prof.td3_start_steps:,} random), then {prof.train_eval_episodes} evaluation episode(s) per seed")
    _, card = recipe.online_version(ilsg.root(), prof, mdp_dataset, progress=_progress(context, "td3"))
    return _version(context, ilsg, mdp_dataset, "td3", card)


@dg.asset(group_name=GROUP, code_version=CODE_VERSION, kinds={"sumo"}, io_manager_key="json_io",
          automation_condition=CHAIN, pool="sumo")
def champion(context: dg.AssetExecutionContext, ilsg: IlsgResource, crr_policy: dict) -> dg.Output:
    """The promotion gate's outcome: the new CRR becomes the champion only if it drives like IDM and is
    not worse than the current champion on E1's safety metrics in the same SUMO runs; the experiments
    evaluate whoever holds the alias after it. Fails — blocking everything downstream — when no CRR
    holds it at all (the first one collided or did not drive)."""
    from models.registry import Registry
    from pipelines.evaluation.promotion import run_gate

    gate = run_gate(ilsg.root(), ilsg.get_profile(), crr_policy["version"], "champion")
    # Who holds it now, not who held it when the gate began (another gate may have moved it meanwhile).
    holder = Registry(ilsg.root()).aliases().get("champion")
    context.log.info(f"gate: {gate.reason}; champion {holder}")
    if holder is None:
        raise dg.Failure(f"no champion: {gate.reason}", metadata={"comparison": dg.MetadataValue.md(gate.table())})
    value = {"version": holder, "candidate": gate.candidate, "promoted": gate.promoted, "reason": gate.reason,
             "previous": gate.incumbent}
    # The name and the weights: a version name is given again after the registry is wiped.
    version = content_version(holder, Registry(ilsg.root()).card(holder)["sha256"])
    return versioned_output(value, data_version=version, metadata={
        "champion": holder, "candidate": gate.candidate, "promoted": gate.promoted, "reason": gate.reason,
        "comparison": dg.MetadataValue.md(gate.table())})
