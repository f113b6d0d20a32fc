"""What the warehouse loads: every source under the data root read into rows of its tables.

Each reader returns `{table: rows}` (a polars DataFrame, or a list of dicts for the small JSON
sources) and an empty result when its source is missing, so a fresh data root gives empty
tables. Nothing here writes; `warehouse.load` puts the rows into DuckDB.
"""

from __future__ import annotations

import json
import math
from datetime import datetime, timezone
from pathlib import Path

import polars as pl

from pipelines import citysim
from pipelines.drops.ingest import HashCache
from pipelines.lake import DROP_MANIFEST
from pipelines.paths import DataRoot

Rows = pl.DataFrame | list[dict]

#: The parquet files of an experiment and the warehouse table each goes to.
EXPERIMENT_TABLES = {"summary": "evaluation_summaries", "episodes": "evaluation_episodes",
                     "decisions": "evaluation_decisions", "collisions": "evaluation_collisions",
                     "vehicles": "evaluation_vehicles", "decision_times": "decision_times"}
RUN_FILE = "run.json"


def to_json(value) -> str | None:
    """Strict JSON text for a JSON column (NaN and infinities as null); None stays NULL."""
    if value is None:
        return None
    return json.dumps(_finite(value), sort_keys=True, default=str)


def _finite(value):
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {str(k): _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    return value


def utc(value) -> datetime | None:
    """An ISO time (any offset) or aware datetime as a naive UTC datetime, the TIMESTAMP columns' convention."""
    if value is None or value == "":
        return None
    dt = value if isinstance(value, datetime) else datetime.fromisoformat(str(value))
    return dt.astimezone(timezone.utc).replace(tzinfo=None) if dt.tzinfo else dt


def _num(value) -> float | None:
    return float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) else None


# --- drops and datasets -------------------------------------------------------------------------------


def _landing_sha256(root: DataRoot, manifest: dict, cache) -> dict[str, str | None]:
    """The current sha256 of each file of a drop where it landed (`landing/<drop>/`, else the folder
    its manifest says it was read from): file key (`trajectories_csv`) -> hash, None when it is gone."""
    folder = root.landing / manifest["drop_id"]
    if not folder.is_dir() and manifest.get("source_dir"):
        folder = Path(manifest["source_dir"])
    out = {}
    for name in citysim.DROP_FILES:
        path = folder / name
        try:
            out[name.replace(".", "_")] = cache.sha256(path) if path.is_file() else None
        except OSError:
            out[name.replace(".", "_")] = None
    return out


def drops(root: DataRoot) -> dict[str, Rows]:
    """lake/drop_manifest: a row per drop, and its `sha256_<file>` columns as rows of drop_files,
    each beside the landing file's sha256 now (`landing_sha256`: what the lineage compares)."""
    rows, files = [], []
    cache = HashCache.of(root)  # read, never saved here: a file the ingest hashed is not read again
    for drop_id in DROP_MANIFEST.partitions(root):
        m = DROP_MANIFEST.read(root, drop_id).row(0, named=True)
        rows.append({"drop_id": m["drop_id"], "site": m.get("site"), "fps": m.get("fps"),
                     "study_approach": m.get("study_approach_json"),
                     "study_approach_is_default": m.get("study_approach_is_default"),
                     "duration_s": m.get("duration_s"), "trajectory_rows": m.get("rows"),
                     "vehicles": m.get("vehicles"),
                     "manifest_path": str(DROP_MANIFEST.path(root, drop_id))})
        landing = _landing_sha256(root, m, cache)
        files += [{"drop_id": m["drop_id"], "file": k.removeprefix("sha256_"), "sha256": v,
                   "landing_sha256": landing.get(k.removeprefix("sha256_"))}
                  for k, v in sorted(m.items()) if k.startswith("sha256_") and v is not None]
    return {"drops": rows, "drop_files": files}


def _drop_file_rows(drops_map: dict, **keys) -> list[dict]:
    return [{**keys, "drop_id": d, "file": f, "sha256": h}
            for d, fs in sorted((drops_map or {}).items()) for f, h in sorted((fs or {}).items())]


def datasets(root: DataRoot) -> dict[str, Rows]:
    """The main MDP dataset and the E3/E4 variant datasets, from their manifest.json."""
    manifests = [("mdp_dataset", None, root.lake_table("mdp_dataset") / "manifest.json")]
    variants = root.lake / "mdp_dataset_variants"
    if variants.is_dir():
        manifests += [(f"mdp_dataset_variants/{p.parent.name}", p.parent.name, p)
                      for p in sorted(variants.glob("*/manifest.json"))]
    rows, drop_rows = [], []
    for source, variant, path in manifests:
        if not path.exists():
            continue
        m = json.loads(path.read_text())
        episodes = m.get("episodes") or {}
        rows.append({"source": source, "variant": variant, "dataset_id": m["dataset_id"],
                     "profile": m.get("profile"), "mdp_config_hash": m.get("mdp_config_hash"),
                     "mdp_config": to_json(m.get("mdp_config")), "state_features": to_json(m.get("state_features")),
                     "transitions": m.get("rows"), "episodes_train": episodes.get("train"),
                     "episodes_validation": episodes.get("validation"), "manifest_path": str(path)})
        drop_rows += _drop_file_rows(m.get("drops"), source=source, dataset_id=m["dataset_id"])
    return {"datasets": rows, "dataset_drops": drop_rows}


# --- the model registry -------------------------------------------------------------------------------


def registry(root: DataRoot) -> dict[str, Rows]:
    """Cards, their drops and curves, aliases and the promotion history."""
    from models.registry import Registry

    reg = Registry(root)
    versions, model_drops, training, evaluation = [], [], [], []
    for card in reg.list():
        v = card["version"]
        opt = card.get("optuna") or {}
        versions.append({
            "version": v, "algorithm": card["algorithm"], "format_version": card.get("format_version"),
            "created_utc": utc(card.get("created_utc")), "sha256": card["sha256"], "checkpoint": card.get("checkpoint"),
            "dataset_id": card.get("dataset_id"), "mdp_config_hash": card.get("mdp_config_hash"),
            "profile": card.get("profile"), "code_version": card.get("code_version"),
            "training_code": card.get("training_code"), "precision": card.get("precision"), "steps": card.get("steps"),
            "seeds": to_json(card.get("seeds")), "hyperparameters": to_json(card.get("hyperparameters")),
            "state_features": to_json(card.get("state_features")), "normalisation": to_json(card.get("normalisation")),
            "reward": to_json(card.get("reward")), "optuna_study": opt.get("study"), "optuna_trial": opt.get("trial"),
            "optuna_value": _num(opt.get("value")), "optuna_params": to_json(opt.get("params")),
            "evaluation": to_json(card.get("evaluation")), "card_path": str(reg.base / "cards" / f"{v}.json"),
        })
        model_drops += _drop_file_rows(card.get("drops"), version=v)
        for i, point in enumerate(card.get("training_curve") or []):
            training += [{"version": v, "point": i, "step": point.get("step"), "metric": k, "value": _num(x)}
                         for k, x in sorted(point.items()) if k != "step" and _num(x) is not None]
        for i, point in enumerate(card.get("evaluation_curve") or []):
            evaluation.append({"version": v, "point": i, **{k: point.get(k) for k in ("epoch", "step", "member", "seed")},
                               "return": _num(point.get("return")), "ttc_mean": _num(point.get("ttc_mean")),
                               "jerk_mean": _num(point.get("jerk_mean"))})
    aliases = [{"alias": a, "version": v} for a, v in sorted(reg.aliases().items())]
    promotions = [{"seq": i, "alias": p["alias"], "version": p["version"], "previous": p.get("previous"),
                   "utc": utc(p.get("utc")), "reason": p.get("reason"), "candidate": to_json(p.get("candidate")),
                   "incumbent": to_json(p.get("incumbent"))} for i, p in enumerate(reg.promotions())]
    return {"model_versions": versions, "model_drops": model_drops, "aliases": aliases, "promotions": promotions,
            "training_curves": training, "evaluation_curves": evaluation}


# --- Optuna -------------------------------------------------------------------------------------------


def _study_storages(root: DataRoot) -> list[tuple[str, object]]:
    """(where, storage) of every study store of the data root: each `optuna/*.journal`, and the
    PostgreSQL database of `ILSG_POSTGRES_URL` when it is set (recorded without its password)."""
    from optuna.storages.journal import JournalFileBackend, JournalStorage

    from pipelines.learning.studies import StudyStore

    # No lock object: reading replays the log and never appends to it.
    out = [(str(path), JournalStorage(JournalFileBackend(str(path))))
           for path in (sorted(root.optuna.glob("*.journal")) if root.optuna.is_dir() else [])]
    store = StudyStore(root)
    if store.url:
        out.append((store.location(""), store.storage("")))
    return out


def tuning(root: DataRoot) -> dict[str, Rows]:
    """Every trial of every study (`optuna/*.journal`, and PostgreSQL when `ILSG_POSTGRES_URL` is set),
    read through Optuna's storage API; `journal` says where the study is."""
    storages = _study_storages(root)
    if not storages:
        return {"tuning_trials": [], "tuning_intermediate_values": []}
    import optuna

    trials, steps = [], []
    for where, storage in storages:
        for summary in optuna.get_all_study_summaries(storage, include_best_trial=False):
            study = optuna.load_study(study_name=summary.study_name, storage=storage)
            multi = len(study.directions) > 1
            direction = ",".join(d.name for d in study.directions)
            for t in study.get_trials(deepcopy=False):
                end, start = t.datetime_complete, t.datetime_start
                trials.append({
                    "study": study.study_name, "trial": t.number, "journal": where, "direction": direction,
                    "state": t.state.name, "value": None if multi else _num(t.value),
                    "objective_values": to_json(t.values), "params": to_json(t.params),
                    "intermediate_values": to_json({str(k): v for k, v in sorted(t.intermediate_values.items())}),
                    "user_attrs": to_json(t.user_attrs), "datetime_start": utc(start), "datetime_complete": utc(end),
                    "duration_s": (end - start).total_seconds() if start and end else None,
                })
                steps += [{"study": study.study_name, "trial": t.number, "journal": where, "step": k,
                           "value": _num(v)} for k, v in sorted(t.intermediate_values.items())]
    return {"tuning_trials": trials, "tuning_intermediate_values": steps}


# --- experiments --------------------------------------------------------------------------------------


def _policy_version(controller: str | None) -> str | None:
    """'policy:crr-v3' → 'crr-v3'; an alias or a file is not a version (run.json names the version)."""
    from models.registry import is_version

    if controller and controller.startswith("policy:"):
        ref = controller.split(":", 1)[1]
        return ref if is_version(ref) else None
    return None


def experiments(root: DataRoot, notes: list[str] | None = None) -> dict[str, Rows]:
    """Every complete experiment under lake/experiments/ (one with its run.json, written last)."""
    out: dict[str, list] = {t: [] for t in ("evaluation_runs", "evaluation_models", "evaluation_faults",
                                            *EXPERIMENT_TABLES.values())}
    base = root.lake / "experiments"
    for exp_dir in sorted(p for p in base.iterdir() if p.is_dir()) if base.is_dir() else []:
        name = exp_dir.name
        run_path = exp_dir / RUN_FILE
        if not run_path.exists():
            if notes is not None:
                notes.append(f"experiment {name}: no {RUN_FILE} yet (incomplete), not loaded")
            continue
        run = json.loads(run_path.read_text())
        tables = {stem: exp_dir / f"{stem}.parquet" for stem in EXPERIMENT_TABLES if (exp_dir / f"{stem}.parquet").exists()}
        out["evaluation_runs"].append({
            "experiment": name, "profile": run.get("profile"), "code_version": run.get("code_version"),
            "code_fingerprint": run.get("code_fingerprint"), "created_utc": utc(run.get("created_utc")),
            "seeds": run.get("seeds"),
            "scenario": to_json(run.get("scenario")), "run": to_json(run), "path": str(exp_dir),
            "tables": to_json(sorted(p.name for p in tables.values())),
        })
        frames = {stem: pl.read_parquet(p, glob=False).with_columns(pl.lit(name).alias("experiment"))
                  for stem, p in tables.items()}
        for stem, df in frames.items():
            out[EXPERIMENT_TABLES[stem]].append(df)
        out["evaluation_models"] += _models(name, run, frames.get("decisions"))
        out["evaluation_faults"] += [{"experiment": name, "fault": f, "config": to_json(cfg)}
                                     for f, cfg in sorted((run.get("faults") or {}).items())]
    return {t: (pl.concat(v, how="diagonal_relaxed") if v and isinstance(v[0], pl.DataFrame) else v)
            for t, v in out.items()}


def _models(experiment: str, run: dict, decisions: pl.DataFrame | None) -> list[dict]:
    """run.json's methods (variant null: every variant) and E3/E4 variants; what the decisions show
    ran fills in a method run.json does not name."""
    rows = [{"experiment": experiment, "method": label, "variant": None, "controller": m.get("controller"),
             "model_version": m.get("model_version") or _policy_version(m.get("controller"))}
            for label, m in sorted((run.get("methods") or {}).items())]
    ran = decisions.select("method", "variant", "controller").unique() if decisions is not None else None
    for variant, v in sorted((run.get("variants") or {}).items()):
        version = v.get("model_version")
        methods = (sorted(ran.filter(pl.col("variant") == variant)["method"].unique().to_list())
                   if ran is not None else [])
        # The variant's retrained CRR runs under the label "crr" (pipelines.experiments.variant_specs).
        for method in methods or [v.get("method", "crr")]:
            rows.append({"experiment": experiment, "method": method, "variant": variant,
                         "controller": f"policy:{version}" if version else None, "model_version": version,
                         "mdp_variant": v.get("mdp_variant"), "w1": _num(v.get("w1")), "w2": _num(v.get("w2")),
                         "w3": _num(v.get("w3"))})
    named = {r["method"] for r in rows}
    if ran is not None:
        for method, controller in sorted(ran.select("method", "controller").unique().iter_rows()):
            if method not in named:
                rows.append({"experiment": experiment, "method": method, "variant": None, "controller": controller,
                             "model_version": _policy_version(controller)})
                named.add(method)
    return rows


def reference() -> dict[str, Rows]:
    """The t quantiles and the metrics' ranges of the interval view, and the criteria of the
    queries' `drives`, from the definitions the report and `ilsg drive-check` use too."""
    from pipelines.driving_criteria import REACHED_MARGIN, REACHED_MIN, SHIELD_MAX, TRAVEL_TIME_RATIO
    from pipelines.metrics import SHARES
    from pipelines.reports.tables import TABLE4_METRICS, TABLE5_METRICS
    from pipelines.stats import T_TABLE_MAX_DF, t_quantile_975

    metrics = dict.fromkeys([*TABLE4_METRICS, *TABLE5_METRICS, "throughput_veh_per_h", *SHARES])
    return {"student_t_975": [{"df": k, "t": t_quantile_975(k)} for k in range(1, T_TABLE_MAX_DF + 1)],
            "metric_range": [{"metric": m, "lower": 0.0, "upper": 1.0 if m in SHARES else None} for m in metrics],
            "drive_criteria": [{"reached_min": REACHED_MIN, "reached_margin": REACHED_MARGIN,
                                "travel_time_ratio": TRAVEL_TIME_RATIO, "shield_max": SHIELD_MAX}]}


def read_all(root: DataRoot, notes: list[str] | None = None) -> dict[str, Rows]:
    """Every table's rows from every source."""
    return {**reference(), **drops(root), **datasets(root), **registry(root), **tuning(root),
            **experiments(root, notes)}
