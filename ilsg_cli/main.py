"""`ilsg`: synthetic drops, drop validation, the main job, the Dagster UI and benchmarks."""

from __future__ import annotations

import json
import os
import signal
import sys
from pathlib import Path

import click

from models import ALGORITHM_NAMES
from models.registry import ALIASES
from pipelines.drops.mdp import VARIANTS
from pipelines.paths import DataRoot
from pipelines.profiles import PROFILES, get_profile
from pipelines.sites import DEFAULT_SITE


def _progress_bar(desc: str):
    from tqdm import tqdm

    bar = tqdm(total=None, desc=desc, unit="step", file=sys.stderr, dynamic_ncols=True, leave=True)

    def update(done: int, total: int) -> None:
        if bar.total != total:
            bar.total = total
        bar.n = done
        bar.refresh()

    return bar, update


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.option("--profile", type=click.Choice(sorted(PROFILES)), default=None,
              help="Run profile (default: $ILSG_PROFILE, else quick).")
@click.option("--home", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Data root (default: $ILSG_HOME, else .ilsg/ in the checkout).")
@click.pass_context
def cli(ctx: click.Context, profile: str | None, home: Path | None) -> None:
    """ilsg: learning safe speed guidance at signalized intersections from drone trajectories."""
    # Exported so that every part of the run (Dagster resources, subprocesses) sees the same choice.
    if profile:
        os.environ["ILSG_PROFILE"] = profile
    if home:
        os.environ["ILSG_HOME"] = str(home.expanduser().resolve())
    if ctx.invoked_subcommand in _STORAGE_COMMANDS:
        from ilsg_assets.instance import describe_storage

        click.echo(describe_storage(DataRoot.resolve()), err=True)


#: The commands that write runs, events or studies: each says first where they go (files or PostgreSQL).
_STORAGE_COMMANDS = ("run", "replace-drop", "tune", "ui", "dashboard")


@cli.command()
@click.option("--minutes", type=float, default=None, help="Minutes of recording (default: the profile's).")
@click.option("--seed", type=int, default=None, help="Random seed (default: the profile's).")
@click.option("--out", "out", type=click.Path(file_okay=False, path_type=Path), required=True,
              help="Drop folder to write (its name is the drop_id), e.g. .ilsg/landing/mydrop.")
@click.option("--site", default=DEFAULT_SITE, show_default=True, help="Site module in pipelines/sites/.")
def synth(minutes: float | None, seed: int | None, out: Path, site: str) -> None:
    """Simulate human drivers in SUMO and write a CitySim-format drop."""
    from pipelines.drops.synth import SynthConfig, synthesize_drop

    prof = get_profile()
    cfg = SynthConfig(minutes=minutes if minutes is not None else prof.synth_minutes,
                      seed=seed if seed is not None else prof.synth_seed, site=site)
    bar, update = _progress_bar(f"synth {out.name}")
    try:
        summary = synthesize_drop(out, cfg, DataRoot.resolve(), progress=update)
    finally:
        bar.close()
    click.echo(f"wrote {summary.drop_dir}: {summary.trajectories:,} trajectories "
               f"({summary.study_trajectories:,} on the study lanes), {summary.rows:,} rows, "
               f"{summary.vehicles_simulated:,} vehicles simulated, {summary.signal_intervals} signal intervals "
               f"({summary.signal_intervals_removed} left out as gaps)")


@cli.command()
@click.argument("drop_dir", type=click.Path(path_type=Path))
def validate(drop_dir: Path) -> None:
    """Check a drop folder against the contract; print a summary, or the first problem and exit 1."""
    from pipelines.drops.ingest import DropError, read_drop

    try:
        drop = read_drop(drop_dir)
    except DropError as e:
        click.echo(f"invalid drop: {e}", err=True)
        sys.exit(1)
    t = drop.trajectories
    click.echo(json.dumps({
        "drop_id": drop.meta.drop_id, "site": drop.meta.site, "fps": drop.meta.fps,
        "rows": t.height, "vehicles": t["car_id"].n_unique(),
        "duration_s": round(float(t["t_s"].max() - t["t_s"].min()), 2),
        "signal_intervals": drop.signal_timing.height,
        "study_approach": drop.meta.study_approach,
        "study_approach_is_default": drop.meta.study_approach_is_default,
        "sha256": drop.sha256,
    }, indent=2))


@cli.command()
@click.argument("drop_dir", type=click.Path(path_type=Path))
@click.option("--out", "out", type=click.Path(dir_okay=False, path_type=Path), required=True,
              help="Parquet file to write the transitions to.")
@click.option("--config", "config_file", type=click.Path(exists=True, dir_okay=False, path_type=Path),
              default=None, help="JSON file of MdpConfig fields (e.g. {\"reward\": {\"w1\": 2.0}}).")
@click.option("--variant", type=click.Choice(VARIANTS),
              default="full", show_default=True, help="Ablation of the paper's section 5.4.")
def mdp(drop_dir: Path, out: Path, config_file: Path | None, variant: str) -> None:
    """Validate a landing-format drop and write its MDP transitions (nothing is written on bad input)."""
    from pipelines.atomic import write_atomic
    from pipelines.drops.ingest import DropError
    from pipelines.drops.mdp import MdpConfig, MdpError, drop_transitions

    try:
        cfg = MdpConfig.from_dict(json.loads(config_file.read_text())) if config_file else MdpConfig()
    except (ValueError, TypeError) as e:
        click.echo(f"invalid MDP config {config_file}: {e}", err=True)
        sys.exit(2)
    cfg = cfg.variant(variant)
    try:
        drop, build = drop_transitions(drop_dir, cfg)  # bounded memory, however long the recording
    except (DropError, MdpError) as e:
        click.echo(f"invalid drop: {e}", err=True)
        sys.exit(1)
    t = build.transitions
    write_atomic(out, lambda tmp: t.write_parquet(tmp, compression="zstd"))
    click.echo(json.dumps({
        "out": str(out), "transitions": t.height, "episodes": t["episode_id"].n_unique(),
        "vehicles": drop.summary.vehicles, "dropped": build.drop_counts,
        "signal_repaired_s": round(build.spat.repaired_s, 2), "signal_gaps": build.spat.gaps,
        "state_features": list(cfg.state_features()), "mdp_config_hash": cfg.config_hash(),
    }, indent=2))


@cli.command("eval")
@click.option("--method", required=True, help="idm, glosa, mpc or policy:REF (a registered model).")
@click.option("--mpr", type=float, multiple=True, default=(1.0,), show_default=True,
              help="CAV market penetration rate among study-approach through vehicles (repeatable).")
@click.option("--volume", multiple=True, default=("medium",), show_default=True,
              help="low, medium, high or vehicles per hour per lane (repeatable).")
@click.option("--seeds", type=int, default=None, help="Seeds per scenario (default: the profile's).")
@click.option("--duration", type=float, default=None, help="Simulated seconds per episode (default: the profile's).")
@click.option("--warmup", type=float, default=None, help="Seconds left out of the metrics (default: the profile's).")
@click.option("--workers", type=int, default=None, help="Worker processes (default: the profile's).")
@click.option("--v2v-loss", is_flag=True, help="Fault: leader features lost.")
@click.option("--v2i-loss", is_flag=True, help="Fault: SPaT lost.")
@click.option("--delay", "delay_steps", type=int, default=0, help="Fault: V2X delay in 0.5 s steps.")
@click.option("--packet-loss", type=float, default=0.0, help="Fault: V2X packet loss probability.")
@click.option("--noise", type=float, default=0.0, help="Fault: Gaussian noise std on d, v, dd, dv.")
@click.option("--zone-start", "zone_start", type=float, default=None,
              help="Where the controller takes a CAV over, m before the stop line (default: a policy's "
                   "control zone from its card; else the site's field of view).")
@click.option("--out", "out", type=click.Path(file_okay=False, path_type=Path), required=True,
              help="Folder for steps/episodes/summary/collisions/decisions parquet.")
def eval_cmd(method, mpr, volume, seeds, duration, warmup, workers, v2v_loss, v2i_loss, delay_steps,
             packet_loss, noise, zone_start, out) -> None:
    """Evaluate a method in SUMO over MPR x volume x seeds; write parquet and print the summary."""
    import polars as pl

    from pipelines.evaluation.runs import evaluate, scenario_grid, write_evaluation
    from pipelines.simulation.faults import FaultConfig
    from pipelines.simulation.scenario import ScenarioConfig

    from pipelines.simulation.controllers import make_controller

    from models.registry import RegistryError

    try:
        controller = make_controller(method)
    except (ValueError, NotImplementedError, RegistryError) as e:
        click.echo(f"cannot evaluate {method!r}: {e}", err=True)
        sys.exit(2)
    prof = get_profile()
    if zone_start is None and hasattr(controller, "model"):  # a policy drives where its data does
        from pipelines.sites import get_site
        from pipelines.support import zone_start_m

        zone_start = zone_start_m(get_site(), controller.model.inputs.support)
    base = ScenarioConfig(duration_s=duration or prof.eval_duration_s,
                          warmup_s=warmup if warmup is not None else prof.eval_warmup_s, zone_start_m=zone_start)
    fault = FaultConfig(v2v_loss=v2v_loss, v2i_loss=v2i_loss, delay_steps=delay_steps,
                        packet_loss=packet_loss, noise_std=noise)
    specs = scenario_grid([method], list(mpr), list(volume), seeds or prof.eval_seeds, base, fault)
    bar, update = _progress_bar(f"eval {method}")
    bar.unit = "episode"
    try:
        result = evaluate(specs, DataRoot.resolve(), workers=workers or prof.eval_workers, progress=update)
    finally:
        bar.close()
    paths = write_evaluation(out, result)
    cols = ["method", "mpr", "volume", "fault", "is_cav", "vehicles", "reached_line_share", "travel_time_mean",
            "ood_share", "ttc_mean", "jerk_mean", "time_headway_mean", "near_miss_2s", "near_miss_05s", "collisions",
            "emergency_braking", "emergency_braking_share", "stopped_share", "throughput_veh_per_h"]
    with pl.Config(tbl_cols=-1, tbl_width_chars=250, float_precision=3, tbl_hide_dataframe_shape=True):
        summary = result.summary()
        click.echo(summary.select([c for c in cols if c in summary.columns]))
    click.echo(f"wrote {', '.join(str(p) for p in paths.values())}")


def _dataset_or_exit(root: DataRoot):
    """The lake's MDP dataset, or a clear message and exit 1 when there is none yet."""
    from pipelines.drops.dataset import read_dataset

    try:
        return read_dataset(root)
    except FileNotFoundError as e:
        click.echo(str(e), err=True)
        sys.exit(1)


@cli.command()
@click.option("--algo", type=click.Choice(ALGORITHM_NAMES), required=True)
@click.option("--steps", type=int, default=None,
              help="Gradient steps (td3: SUMO steps per seed, online); default: the profile's.")
@click.option("--epochs", type=int, default=None,
              help="Epochs of an offline algorithm, each followed by SUMO evaluation episodes (default: the profile's).")
@click.option("--no-eval", is_flag=True, help="Skip the per-epoch SUMO evaluation.")
@click.option("--seeds", default=None, help="Comma-separated seeds trained together (default: the profile's count).")
@click.option("--batch-size", type=int, default=256, show_default=True)
@click.option("--out", "out", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Checkpoint file to write (.pt, weights only).")
@click.option("--register", is_flag=True, help="Register the trained model as a new version in the registry.")
@click.option("--from-study", "study_name", default=None,
              help="Take the hyperparameters of this Optuna study's best trial (crr only); recorded in the card.")
@click.option("--precision", type=click.Choice(["bf16", "fp32"]), default=None,
              help="Network passes in bfloat16 autocast or float32 (default: bf16 where the algorithm has it "
                   "and this machine has bf16 in hardware, else fp32; ILSG_PRECISION overrides).")
@click.option("--workers", type=click.IntRange(min=1), default=None,
              help="Processes the seeds train in, side by side (default: the profile's train_workers); "
                   "the same model either way offline, deterministic per seeds and parts for td3.")
def train(algo: str, steps: int | None, epochs: int | None, no_eval: bool, seeds: str | None, batch_size: int,
          out: Path | None, register: bool, study_name: str | None, precision: str | None,
          workers: int | None) -> None:
    """Train an algorithm on the MDP dataset in the lake (the training split; td3 online in SUMO)."""
    from pipelines.learning import recipe

    prof, root = get_profile(), DataRoot.resolve()
    ds = _dataset_or_exit(root)
    seed_list = tuple(int(x) for x in seeds.split(",")) if seeds else tuple(range(prof.train_seeds))
    if out is None and not register:
        click.echo("nothing to keep the model in: give --out FILE.pt and/or --register", err=True)
        sys.exit(2)
    params, lineage = {"batch_size": batch_size}, None
    if study_name:
        if algo != "crr":
            click.echo("--from-study tunes CRR only", err=True)
            sys.exit(2)
        study, storage = _study_or_exit(root, study_name)
        try:
            lineage = recipe.study_lineage(study, study_name, storage)
        except ValueError:  # Optuna: no completed trial
            click.echo(f"study {study_name!r} at {storage} has no completed trial yet: nothing to train from "
                       f"({len(study.trials)} trials; ilsg tune --study {study_name})", err=True)
            sys.exit(1)
        params = {**params, **lineage["params"]}
    episodes = 0 if no_eval else None
    if algo == "td3":
        n = steps or prof.td3_env_steps
        click.echo(f"td3 online: {n} SUMO steps per seed ...", err=True)
        run, card = recipe.online_version(root, prof, ds, steps=n, eval_episodes=episodes, seeds=seed_list,
                                          register=register, precision=precision, params=params,
                                          workers=workers)
    else:
        n = steps or prof.train_steps
        bar, update = _progress_bar(f"train {algo}")
        bar.unit = "epoch"
        try:
            run, card = recipe.offline_version(root, prof, ds, algo, params=params, optuna=lineage, steps=n,
                                               epochs=epochs, eval_episodes=episodes, seeds=seed_list,
                                               register=register, progress=lambda k, total, rows: update(k, total),
                                               precision=precision, workers=workers)
        finally:
            bar.close()
    summary = {"algorithm": algo, "steps": n, "seeds": list(seed_list), "precision": run.model.precision,
               "dataset_id": ds.dataset_id,
               "train_rows": ds.manifest["rows_by_split"].get("train"), "features": list(run.model.features),
               "last": run.history[-1] if run.history else {},
               "evaluation": run.evaluation_curve[-len(seed_list):] if run.evaluation_curve else []}
    if out is not None:
        summary["out"] = str(run.model.save(out))
    if card is not None:
        summary |= {"version": card["version"], "sha256": card["sha256"]}
    click.echo(json.dumps(summary, indent=2))


def _existing_study(root: DataRoot, name: str):
    """A study of the data root by its name, or None when there is none; and where it is (or would be)."""
    import optuna

    from pipelines.learning.studies import StudyStore

    store = StudyStore(root)
    study = optuna.load_study(study_name=name, storage=store.storage(name)) if store.exists(name) else None
    return study, store.location(name)


def _study_or_exit(root: DataRoot, name: str):
    """A study of the data root by its name, and where it is; exit 1 when there is none."""
    study, location = _existing_study(root, name)
    if study is None:
        click.echo(f"no study {name!r} at {location} (ilsg tune first)", err=True)
        sys.exit(1)
    return study, location


@cli.command()
@click.option("--trials", type=int, default=None, help="Finished trials the study should hold (default: the profile's).")
@click.option("--study", "study_name", default="crr", show_default=True, help="Study name (its journal file too).")
@click.option("--workers", type=click.IntRange(min=1), default=None,
              help="Worker processes sharing the study, one torch thread each (default: the profile's "
                   "tune_workers; with ILSG_POSTGRES_URL, `ilsg tune --study NAME` on other machines joins them).")
def tune(trials: int | None, study_name: str, workers: int | None) -> None:
    """Tune CRR with Optuna on the lake's MDP dataset; the study resumes from $ILSG_HOME/optuna/NAME.journal,
    or from the PostgreSQL database of ILSG_POSTGRES_URL."""
    from models.tuning import FINISHED, rung_survival
    from pipelines.learning.recipe import study_path, tune_crr
    from pipelines.learning.workers import WorkerFailed, trials_by_worker
    from pipelines.writer_lock import DataRootBusy

    prof, root = get_profile(), DataRoot.resolve()
    ds = _dataset_or_exit(root)
    wanted = trials or prof.tune_trials
    bar, update = _progress_bar(f"tune {study_name}")
    bar.unit = "trial"
    resumed, _ = _existing_study(root, study_name)  # a resumed study's bar starts at the trials it holds
    update(len(resumed.get_trials(deepcopy=False, states=FINISHED)) if resumed else 0, wanted)

    def progress(study, trial) -> None:
        """The study's finished trials (resumed ones and every worker's), the pruned among them, the best value."""
        finished = study.get_trials(deepcopy=False, states=FINISHED)  # not the failed ones a killed tuner left
        update(len(finished), wanted)
        pruned = sum(t.state.name == "PRUNED" for t in finished)
        try:
            bar.set_postfix(best=round(study.best_value, 3), pruned=pruned)
        except ValueError:  # no trial completed yet
            bar.set_postfix(pruned=pruned)

    try:
        study = tune_crr(root, prof, ds, study_name, trials=trials, workers=workers, callbacks=[progress])
    except (DataRootBusy, WorkerFailed) as e:
        click.echo(f"ilsg tune: {e}", err=True)
        sys.exit(1)
    finally:
        bar.close()
    states = [t.state.name for t in study.trials]
    best = study.best_trial if "COMPLETE" in states else None
    spent = rung_survival(study)
    # Other workers (other machines) may still run the study's last trials: this one's part is done.
    click.echo(json.dumps({"study": study_name, "storage": str(study_path(root, study_name)),
                           "trials": len(study.trials), "finished": spent["finished"],
                           "running_elsewhere": states.count("RUNNING"),
                           "best_value": best and best.value, "best_params": best and best.params,
                           "best_trial": best and best.number, "workers": trials_by_worker(study),
                           "pruning": spent}, indent=2))
    if best is None and "RUNNING" not in states:
        click.echo(f"ilsg tune: study {study_name} has no completed trial", err=True)
        sys.exit(1)


@cli.command()
@click.option("--study", "study_name", default=None,
              help="The study to show (default: every study in PostgreSQL; else the newest journal).")
@click.option("--port", type=int, default=8080, show_default=True)
@click.option("--host", default="127.0.0.1", show_default=True)
def dashboard(study_name: str | None, port: int, host: str) -> None:
    """Start optuna-dashboard on the studies' storage (a journal file, or the PostgreSQL database)."""
    from pipelines.learning.studies import StudyStore

    root = DataRoot.resolve()
    store = StudyStore(root)
    exe = Path(sys.executable).with_name("optuna-dashboard")
    if not exe.exists():
        click.echo("ilsg dashboard: optuna-dashboard is not installed: pip install -e '.[dashboard]'", err=True)
        sys.exit(1)
    if study_name is None and store.kind == "journal":
        journals = sorted(root.optuna.glob("*.journal"), key=lambda p: p.stat().st_mtime) if root.optuna.is_dir() else []
        if not journals:
            click.echo(f"ilsg dashboard: no study under {root.optuna} (ilsg tune first)", err=True)
            sys.exit(1)
        study_name = journals[-1].stem
    if study_name is not None and not store.exists(study_name):
        click.echo(f"ilsg dashboard: no study {study_name!r} at {store.location(study_name)} (ilsg tune first)",
                   err=True)
        sys.exit(1)
    target = store.dashboard_target(study_name or "")
    click.echo(f"optuna-dashboard on {store.location(study_name or '')}: http://{host}:{port}/", err=True)
    # An ignored SIGTERM would outlive the exec (pipelines/worker_process.py says how it comes to be).
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    os.execv(str(exe), [str(exe), target, "--host", host, "--port", str(port)])


@cli.group()
def models() -> None:
    """The model registry: versions, their cards, and the champion/challenger aliases."""


@models.command("list")
@click.option("--json", "as_json", is_flag=True)
def models_list(as_json: bool) -> None:
    """Every registered version with its algorithm, dataset, steps and aliases."""
    from models.registry import Registry, RegistryError

    try:
        cards = Registry(DataRoot.resolve()).list()
    except RegistryError as e:
        click.echo(f"ilsg models list: {e}", err=True)
        sys.exit(1)
    rows = [{k: c.get(k) for k in ("version", "algorithm", "dataset_id", "steps", "seeds", "created_utc",
                                   "aliases", "sha256")} for c in cards]
    if as_json:
        click.echo(json.dumps(rows))
        return
    if not rows:
        click.echo("no model registered yet (ilsg train --register)")
    for r in rows:
        click.echo(f"{r['version']:>10}  {r['algorithm']:>4}  dataset {r['dataset_id']}  steps {r['steps']:>6}  "
                   f"seeds {r['seeds']}  {r['created_utc']}  {','.join(r['aliases'])}")


@models.command("show")
@click.argument("ref")
def models_show(ref: str) -> None:
    """A version's or alias's card (lineage, hyperparameters, training curve)."""
    from models.registry import Registry, RegistryError

    try:
        click.echo(json.dumps(Registry(DataRoot.resolve()).card(ref), indent=2))
    except RegistryError as e:
        click.echo(str(e), err=True)
        sys.exit(1)


@models.command("promote")
@click.argument("version")
@click.option("--alias", type=click.Choice(ALIASES), default="champion", show_default=True)
@click.option("--seeds", type=int, default=None, help="Evaluation seeds (default: the profile's).")
def models_promote(version: str, alias: str, seeds: int | None) -> None:
    """Evaluate VERSION and the alias's holder in the same SUMO runs; move the alias only if VERSION
    is not worse on near-miss rates and collisions."""
    from pipelines.evaluation.promotion import run_gate
    from models.registry import RegistryError

    root, prof = DataRoot.resolve(), get_profile()
    try:
        gate = run_gate(root, prof, version, alias, seeds)
    except RegistryError as e:
        click.echo(str(e), err=True)
        sys.exit(1)
    ok, why = gate.promoted, gate.reason
    click.echo(gate.summary.select("method", "reached_line_share", "travel_time_mean", "near_miss_2s", "near_miss_05s",
                                   "collisions", "ttc_mean", "jerk_mean"))
    click.echo(("promoted: " if ok else "not promoted: ") + why)
    if not ok:
        sys.exit(3)


def _print_e1(root: DataRoot) -> None:
    """E1's method table (Table 4's columns) from the warehouse, if it was built, and whether its
    learned policies drive (`pipelines.evaluation.acceptance`)."""
    from pipelines.evaluation.acceptance import drive_checks, passed, render
    from warehouse.query import E1_COLUMNS, WarehouseError, canned, run_query

    try:
        table = run_query(canned("method_comparison"), root)
    except (WarehouseError, FileNotFoundError) as e:
        click.echo(f"no E1 table yet: {e}")
        return
    cols = E1_COLUMNS
    import polars as pl

    with pl.Config(tbl_rows=20, tbl_cols=len(cols), tbl_width_chars=250, float_precision=3,
                   tbl_hide_dataframe_shape=True, tbl_hide_column_data_types=True):
        click.echo("E1 — method comparison (CAVs in the control zone, MPR 1, medium volume; 95 % CI over seeds):")
        click.echo(table.select([c for c in cols if c in table.columns]))
    try:
        checks = drive_checks(table)
    except ValueError as e:
        click.echo(f"drive check: {e}")
        return
    click.echo(f"Do the learned policies drive? {'yes' if passed(checks) else 'NO'} (ilsg drive-check):")
    click.echo(render(checks))
    click.echo(_not_driving_lines(root))


def _not_driving_rows(root: DataRoot) -> tuple[list[dict], int, list[str]]:
    """The E2-E5 rows whose CAVs do not drive against their experiment's reference (the `drives`
    column of the `mpr_sweep`, `ablations` and `robustness` queries, on the summary's pooled
    vehicle-steps: the report judges the means over seeds by the same criteria, E2's over all
    vehicles), how many rows were judged, and the queries that could not run."""
    import polars as pl

    from warehouse.query import WarehouseError, canned, run_query

    out, judged, failed = [], 0, []
    # (query, its row's keys, its experiment where the query has no `experiment` column)
    for query, keys, experiment in (("mpr_sweep", ("volume", "mpr"), "e2_mixed_traffic"),
                                    ("ablations", ("variant",), None),
                                    ("robustness", ("fault",), "e5_robustness")):
        try:
            table = run_query(canned(query), root)
        except (WarehouseError, FileNotFoundError) as e:
            failed.append(f"{query}: {e}")
            continue
        judged += table["drives"].is_not_null().sum()
        for r in table.filter(pl.col("drives") == False).iter_rows(named=True):  # noqa: E712 (NULL: not judged)
            out.append({"experiment": experiment or r["experiment"], "method": r["method"], **{k: r[k] for k in keys},
                        "reached_line_share": r["reached_line_share"], "travel_time_mean": r["travel_time_mean"]})
    return out, judged, failed


def _row_label(r: dict) -> str:
    """A judged row as the report names it: its variant, its fault, or its MPR and volume."""
    if "mpr" in r:
        return f"MPR {r['mpr']:g}, volume {r['volume']} (CAVs)"
    return str(r.get("variant") or r.get("fault"))


def _not_driving_lines(root: DataRoot) -> str:
    rows, judged, failed = _not_driving_rows(root)
    lines = [f"E2-E5: cannot say which rows drive ({f})" for f in failed]
    if not rows:
        return "\n".join(lines + [f"E2-E5: all {judged} MPRs, variants and faults judged drive against their "
                                  "experiment's reference" if judged else "E2-E5: no MPR, variant or fault to judge"])
    lines.append("E2-E5 rows that do not drive against their experiment's reference (not part of this check; "
                 "the report marks them):")
    for r in rows:
        reached = "-" if r["reached_line_share"] is None else f"{100 * r['reached_line_share']:.1f} %"
        travel = "-" if r["travel_time_mean"] is None else f"{r['travel_time_mean']:.1f} s"
        lines.append(f"  {r['experiment']}: {r['method']} {_row_label(r)}: reached {reached}, "
                     f"zone travel time {travel}")
    return "\n".join(lines)


@cli.command("drive-check")
@click.option("--json", "as_json", is_flag=True, help="The criteria as JSON.")
def drive_check(as_json: bool) -> None:
    """Whether E1's learned policies drive: reached share, zone travel time against IDM's, collisions,
    the share the safety law cut, out-of-support share, CRR's jerk and near-miss rate against IDM's;
    exit 1 when one fails. Below, the E2-E5 rows that do not drive against their experiment's
    reference (information only: not part of the exit code)."""
    from pipelines.evaluation.acceptance import drive_checks, passed, render
    from warehouse.query import WarehouseError, canned, run_query

    root = DataRoot.resolve()
    try:
        checks = drive_checks(run_query(canned("method_comparison"), root))  # E1's acceptance
    except (WarehouseError, FileNotFoundError, ValueError) as e:
        click.echo(f"ilsg drive-check: {e}", err=True)
        sys.exit(2)
    if as_json:
        click.echo(json.dumps({"passed": passed(checks), "methods": checks,
                               "experiments_not_driving": _not_driving_rows(root)[0]}, indent=2))
    else:
        click.echo(render(checks))
        click.echo(_not_driving_lines(root))
    if not passed(checks):
        sys.exit(1)


@cli.command()
@click.option("--force", is_flag=True, help="Re-run the chain over all drops even when nothing is new.")
def run(force: bool) -> None:
    """The main job: materialize the whole asset graph for every drop in landing/ (synthetic drop if empty)."""
    from ilsg_assets.definitions import defs
    from ilsg_assets.main_job import ALL_DROPS, run_main_job
    from pipelines.drops.synth import SynthConfig, synthesize_drop
    from pipelines.writer_lock import DataRootBusy

    from models.hardware import default_precision, native_bf16

    root, prof = DataRoot.resolve(), get_profile()
    click.echo(f"ilsg main job: profile {prof.name}, data root {root.home}, training in {default_precision()} "
               f"(bf16 in this CPU's hardware: {'yes' if native_bf16('cpu') else 'no'}; ILSG_PRECISION overrides)")

    def synthesize(drop_id: str) -> None:
        bar, update = _progress_bar(f"synth {drop_id}")
        try:
            synthesize_drop(root.landing / drop_id,
                            SynthConfig(minutes=prof.synth_minutes, seed=prof.synth_seed), root, progress=update)
        finally:
            bar.close()

    try:
        result = run_main_job(root, prof, defs(), synthesize, say=click.echo, force=force)
    except DataRootBusy as e:
        click.echo(f"ilsg run: {e}", err=True)
        sys.exit(1)
    for drop in result.drops:
        if drop in result.failed:
            click.echo(f"  {drop}: SET ASIDE ({result.failed[drop]})")
        else:
            click.echo(f"  {drop}: ok  raw: {root.lake_partition('raw_trajectories', drop)}")
    if ALL_DROPS in result.failed:
        click.echo(f"  chain: FAILED ({result.failed[ALL_DROPS]})")
    _print_e1(root)
    click.echo(f"Report:    {root.reports / 'report.md'} (figures beside it)")
    click.echo(f"Warehouse: {root.warehouse}  (ilsg sql --query method_comparison; ilsg sql --list)")
    click.echo(f"Registry:  {root.registry}  (ilsg models list); Dagster runs in {root.dagster} (make ui)")
    if not result.success:
        set_aside = [d for d in result.drops if d in result.failed]
        if set_aside:
            click.echo(f"ilsg run: drop(s) set aside: {', '.join(set_aside)} (the reasons above)", err=True)
        sys.exit(1)


@cli.command("replace-drop")
@click.argument("drop_id")
def replace_drop_cmd(drop_id: str) -> None:
    """Replace an ingested drop on purpose with the files now in landing/DROP_ID/: re-ingest it and
    rebuild everything downstream (dataset, models, experiments, report, warehouse) with its new sha256."""
    from ilsg_assets.definitions import defs
    from ilsg_assets.main_job import ALL_DROPS, replace_drop
    from pipelines.writer_lock import DataRootBusy

    root, prof = DataRoot.resolve(), get_profile()
    try:
        result = replace_drop(root, prof, defs(), drop_id, say=click.echo)
    except DataRootBusy as e:
        click.echo(f"ilsg replace-drop: {e}", err=True)
        sys.exit(1)
    if drop_id in result.failed:
        click.echo(f"ilsg replace-drop: drop {drop_id} not replaced: {result.failed[drop_id]}", err=True)
        sys.exit(1)
    if ALL_DROPS in result.failed:
        click.echo(f"ilsg replace-drop: drop {drop_id} replaced, but the chain failed: {result.failed[ALL_DROPS]}",
                   err=True)
        sys.exit(1)
    click.echo(f"drop {drop_id} replaced; everything downstream rebuilt (ilsg sql --query lineage)")


@cli.command()
@click.option("--port", type=int, default=3000, show_default=True)
@click.option("--host", default="127.0.0.1", show_default=True)
def ui(port: int, host: str) -> None:
    """Start `dagster dev` on this project, with the instance under the data root."""
    from ilsg_assets.instance import prepare_dagster_home

    root = DataRoot.resolve()
    os.environ.setdefault("DAGSTER_HOME", str(prepare_dagster_home(root)))
    from ilsg_assets.instance import write_workspace

    exe = Path(sys.executable).with_name("dagster")
    workspace = write_workspace(root)
    # Started from the instance folder: no stray dagster.yaml in the working directory competes with it.
    os.chdir(workspace.parent)
    os.execv(str(exe), [str(exe), "dev", "-w", str(workspace), "-h", host, "-p", str(port)])


@cli.command("site")
@click.option("--site", default=DEFAULT_SITE, show_default=True)
def site_cmd(site: str) -> None:
    """Build (or reuse) the site's SUMO network and print its facts."""
    from pipelines.sites import get_site
    from pipelines.sites.network import build_network

    s = get_site(site)
    net = build_network(s, DataRoot.resolve())
    click.echo(json.dumps({"site": s.name, "title": s.title, "network": str(net),
                           "study_approach": s.default_study_approach(),
                           "signal_groups": {g.name: g.description for g in s.signal_groups}}, indent=2))


@cli.group()
def bench() -> None:
    """Benchmarks: each reports a figure next to its reference, measured in the same run."""


def _bench_command(name: str, benchmark: str, default_minutes: float, doc: str):
    """A `bench NAME` subcommand: run the drop stage's `benchmark` (a function of
    `pipelines.drops.benchmark`) on a synthetic drop, print JSON or a table."""

    @bench.command(name, help=doc)
    @click.option("--minutes", type=float, default=default_minutes, show_default=True,
                  help="Length of the synthetic drop.")
    @click.option("--json", "as_json", is_flag=True, help="Print one JSON object.")
    def command(minutes: float, as_json: bool) -> None:
        from pipelines.drops import benchmark as drop_benchmarks

        run = {"bench_ingest": drop_benchmarks.bench_ingest, "bench_mdp": drop_benchmarks.bench_mdp}[benchmark]
        res = run(DataRoot.resolve(), minutes)
        if as_json:
            click.echo(json.dumps(res))
        else:
            for k, v in res.items():
                click.echo(f"{k:>14}: {v}")

    return command


_bench_command("ingest", "bench_ingest", 60.0, "Reading and validating a drop, next to the floor: its CSV read and written as parquet.")
_bench_command("mdp", "bench_mdp", 60.0, "The MDP build from a drop's CSV, next to the floor: reading that CSV and writing it as parquet.")


@bench.command("sim")
@click.option("--duration", type=float, default=600.0, show_default=True, help="Simulated seconds.")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object.")
def bench_sim(duration: float, as_json: bool) -> None:
    """A controlled SUMO run (MPC) next to the plain sumo binary on the same scenario; per-decision times."""
    from pipelines.simulation.benchmark import bench_sim as run_bench

    res = run_bench(DataRoot.resolve(), duration)
    click.echo(json.dumps(res) if as_json else "\n".join(f"{k:>24}: {v}" for k, v in res.items()))


@bench.command("train")
@click.option("--algo", type=click.Choice(["crr", "bcq"]), default="crr", show_default=True)
@click.option("--seeds", type=int, default=5, show_default=True, help="Seeds trained together (ensemble members).")
@click.option("--steps", type=int, default=20, show_default=True, help="Gradient steps per timed turn.")
@click.option("--repeats", type=int, default=5, show_default=True, help="Interleaved turns; the best counts.")
@click.option("--batch-size", type=int, default=256, show_default=True)
@click.option("--hidden", default="256,256", show_default=True, help="Hidden layer sizes, comma-separated.")
@click.option("--no-d3rlpy", is_flag=True, help="Leave d3rlpy out (it is left out anyway when not installed).")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object.")
def bench_train(algo: str, seeds: int, steps: int, repeats: int, batch_size: int, hidden: str, no_d3rlpy: bool,
                as_json: bool) -> None:
    """Seed-steps/s of our ensemble (each precision) next to d3rlpy's same algorithm, same data and sizes."""
    from models.training_speed import bench_train as run_bench

    res = run_bench(algo=algo, seeds=seeds, steps=steps, repeats=repeats, batch_size=batch_size,
                    hidden=tuple(int(h) for h in hidden.split(",")), d3rlpy=False if no_d3rlpy else None)
    click.echo(json.dumps(res) if as_json else "\n".join(f"{k:>26}: {v}" for k, v in res.items()))


@bench.command("tune")
@click.option("--trials", type=int, default=16, show_default=True, help="Trials in the generation.")
@click.option("--seeds", type=int, default=2, show_default=True, help="Seeds per trial.")
@click.option("--steps", type=int, default=50, show_default=True, help="Gradient steps per trial.")
@click.option("--hidden", default="256,256", show_default=True, help="Hidden layer sizes, comma-separated.")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object.")
def bench_tune(trials: int, seeds: int, steps: int, hidden: str, as_json: bool) -> None:
    """A tuning generation trained as one ensemble against its trials one after another: trials per hour."""
    from models.training_speed import bench_tune as run_bench

    res = run_bench(trials=trials, seeds=seeds, steps=steps, hidden=tuple(int(h) for h in hidden.split(",")))
    click.echo(json.dumps(res) if as_json else "\n".join(f"{k:>26}: {v}" for k, v in res.items()))


@bench.command("pool")
@click.option("--ensembles", type=int, default=4, show_default=True, help="Independent CRR ensembles (E4: 4).")
@click.option("--members", type=int, default=20, show_default=True, help="Seeds per ensemble (E4: 20).")
@click.option("--steps", type=int, default=100, show_default=True, help="Gradient steps per ensemble.")
@click.option("--workers", type=int, default=2, show_default=True, help="Worker processes.")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object.")
def bench_pool(ensembles: int, members: int, steps: int, workers: int, as_json: bool) -> None:
    """Independent ensembles trained one after another here against side by side in worker processes."""
    from pipelines.learning.benchmark import bench_pool as run_bench

    res = run_bench(ensembles=ensembles, members=members, steps=steps, workers=workers)
    click.echo(json.dumps(res) if as_json else "\n".join(f"{k:>26}: {v}" for k, v in res.items()))


from ilsg_cli.sql import sql  # noqa: E402  (the warehouse's query command lives in its own module)

cli.add_command(sql)

if __name__ == "__main__":
    cli()
