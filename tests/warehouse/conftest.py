"""A small real data root for the warehouse: one ingested drop, its MDP dataset (and a variant's
manifest), a real Optuna journal, CRR and BC trained a few steps and registered, promotions, and
tiny real SUMO experiments E1, E2, E3, E5 and E6 written as the experiment contract says."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import optuna
import polars as pl
import pytest
import torch

from models.bc import BC, BCConfig
from models.crr import CRR, CRRConfig
from models.data import training_split
from models.registry import Registry
from models.tuning import search_space
from pipelines.learning.recipe import training_code
from pipelines.learning.studies import journal
from pipelines.atomic import write_atomic, write_text_atomic
from pipelines.simulation.controllers import make_controller
from pipelines.drops.dataset import build_dataset, write_dataset
from pipelines.experiments.common import Inputs, finish
from pipelines.experiments.e6_decision_time import time_decisions
from pipelines.profiles import get_profile
from pipelines.evaluation.runs import EpisodeSpec, evaluate, scenario_grid
from pipelines.simulation.faults import FaultConfig
from pipelines.drops.ingest import read_drop
from pipelines.lake import write_partition
from pipelines.drops.mdp import MdpConfig, build_transitions
from pipelines.paths import DataRoot
from pipelines.simulation.scenario import ScenarioConfig

BASE = ScenarioConfig(duration_s=150.0, warmup_s=30.0)
SEEDS = 2


def _ingest(root: DataRoot, drop_dir) -> tuple[str, dict]:
    drop = read_drop(drop_dir)
    drop_id = drop.meta.drop_id
    write_partition(root, "raw_trajectories", drop_id, drop.trajectories)
    write_partition(root, "raw_signal_timing", drop_id, drop.signal_timing)
    duration = float(drop.trajectories["t_s"].max() - drop.trajectories["t_s"].min())
    manifest = drop.meta.manifest_row(drop.sha256, duration, drop.trajectories.height,
                                      drop.trajectories["car_id"].n_unique())
    write_partition(root, "drop_manifest", drop_id, manifest)
    return drop_id, drop.sha256


def _study(root: DataRoot) -> optuna.Study:
    """A real journal study over the CRR search space: two complete trials and one pruned."""
    study = optuna.create_study(study_name="crr", storage=journal(root.optuna / "crr.journal"),
                                direction="maximize", sampler=optuna.samplers.RandomSampler(seed=0))

    def objective(trial: optuna.Trial) -> float:
        params = search_space(trial)
        score = -abs(np.log10(params["actor_lr"]) + 4)
        for epoch in range(2):
            trial.report(score - 1 + epoch, epoch)
            trial.set_user_attr(f"epoch{epoch}", [{"return": score, "ttc_mean": float("nan")}])
            if trial.number == 2:  # pruned at its first evaluation
                raise optuna.TrialPruned()
        return score

    study.optimize(objective, n_trials=3)
    return study


def _write_experiment(inputs: Inputs, name: str, specs: list[EpisodeSpec], run: dict,
                      extra: dict[str, pl.DataFrame] | None = None) -> None:
    """Through the producer the experiments use (`pipelines.experiments.common.finish`)."""
    result = evaluate(specs, inputs.root) if specs else None
    finish(inputs, name, {"scenario": BASE.as_dict(), "seeds": SEEDS, **run}, result, extra)


def _decision_times(controllers: dict[str, str], states: np.ndarray) -> pl.DataFrame:
    return time_decisions({label: make_controller(method) for label, method in controllers.items()}, states)


@pytest.fixture(scope="session")
def wh_root(tmp_path_factory, small_drop) -> dict:
    """The data root and the facts the tests check against."""
    root = DataRoot(tmp_path_factory.mktemp("warehouse_home"))
    drop_id, sha256 = _ingest(root, small_drop)
    cfg = MdpConfig()
    drop = read_drop(small_drop)
    build = build_transitions(drop.trajectories, drop.signal_timing, drop.meta, cfg)
    write_partition(root, "mdp_transitions", drop_id, build.transitions)
    hashes = {drop_id: {name.replace(".", "_"): digest for name, digest in sha256.items()}}
    ds = build_dataset({drop_id: build.transitions}, hashes, cfg, "smoke")
    write_dataset(root, ds)
    variant = build_dataset({drop_id: build.transitions}, hashes, cfg.variant("jerk_minus"), "smoke")
    write_text_atomic(root.lake / "mdp_dataset_variants" / "jerk_minus" / "manifest.json",
                      json.dumps(variant.manifest, sort_keys=True))

    study = _study(root)
    data = training_split(ds)
    torch.manual_seed(0)
    crr = CRR(CRRConfig(seeds=(0,), hidden=(16, 16), batch_size=32), data.inputs)
    crr_history = crr.fit(data, 4, log_every=1)
    reg = Registry(root)
    optuna_lineage = {"study": "crr", "storage": str(root.optuna / "crr.journal"), "trial": study.best_trial.number,
                      "value": study.best_value, "params": study.best_params}
    curve = [{"epoch": 0, "step": 4, "member": 0, "seed": 0, "return": -12.5, "ttc_mean": 9.0, "jerk_mean": 0.7}]
    crr_card = reg.register(crr, dataset_manifest=ds.manifest, history=crr_history, profile="smoke",
                            optuna=optuna_lineage, evaluation_curve=curve, training_code=training_code())
    bc = BC(BCConfig(seeds=(0,), hidden=(16,), batch_size=32), data.inputs)
    bc_card = reg.register(bc, dataset_manifest=ds.manifest, history=bc.fit(data, 3, log_every=1), profile="smoke")
    gate_row = {"method": crr_card["version"], "is_cav": True, "near_miss_2s": 0.0, "near_miss_05s": 0.0,
                "collisions": 0, "ttc_mean": 15.0, "jerk_mean": 0.5, "reached_line_share": 1.0, "travel_time_mean": 40.0,
                "shield_share": 0.02}
    idm_row = {**gate_row, "method": "idm"}
    assert reg.promote(crr_card["version"], "champion", gate_row, None, idm=idm_row)[0]
    assert reg.promote(bc_card["version"], "challenger", {**gate_row, "method": bc_card["version"]}, None,
                       idm=idm_row)[0]

    crr_v, bc_v = crr_card["version"], bc_card["version"]
    inputs = Inputs(root, get_profile("smoke"), ds, crr_v, {"bc": bc_v})
    methods = {"crr": f"policy:{crr_v}", "bc": f"policy:{bc_v}", "glosa": "glosa", "idm": "idm"}
    # Workers resolve policy:VERSION in $ILSG_HOME's registry: point it at this root while evaluating.
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("ILSG_HOME", str(root.home))
        _write_experiment(inputs, "e1_methods", scenario_grid(methods, [1.0], ["medium"], SEEDS, BASE), {
            "methods": {label: {"controller": c, "model_version": c.removeprefix("policy:") if c.startswith("policy:")
                                else None} for label, c in methods.items()}})
        _write_experiment(inputs, "e2_mixed_traffic",
                          scenario_grid({"crr": f"policy:{crr_v}"}, [0.5, 1.0], ["medium"], SEEDS, BASE),
                          {"methods": {"crr": {"controller": f"policy:{crr_v}", "model_version": crr_v}}})
        _write_experiment(inputs, "e3_ablations",
                          [EpisodeSpec(f"policy:{crr_v}", replace(BASE, seed=s, variant="full"), label="crr")
                           for s in range(SEEDS)],
                          {"variants": {"full": {"mdp_variant": "full", "w1": 1.0, "w2": 1.0, "w3": 1.0,
                                                 "model_version": crr_v}}})
        fault_cfgs = {f.name: f for f in (FaultConfig(), FaultConfig(v2v_loss=True))}
        _write_experiment(inputs, "e5_robustness",
                          [EpisodeSpec(f"policy:{crr_v}", BASE, f, label="crr") for f in fault_cfgs.values()],
                          {"methods": {"crr": {"controller": f"policy:{crr_v}", "model_version": crr_v}},
                           "faults": {n: f.as_dict() for n, f in fault_cfgs.items()}})
        states = ds.transitions.select(list(data.features)).head(20).to_numpy()
        _write_experiment(inputs, "e6_decision_time", [], {
            "methods": {"crr": {"controller": f"policy:{crr_v}", "model_version": crr_v},
                        "mpc": {"controller": "mpc", "model_version": None}}},
            extra={"decision_times": _decision_times({"crr": f"policy:{crr_v}", "mpc": "mpc"}, states)})
    # An experiment still being written (no run.json yet) is not loaded.
    partial = root.lake / "experiments" / "e4_reward_weights"
    partial.mkdir(parents=True)
    write_atomic(partial / "summary.parquet",
                 lambda tmp: pl.read_parquet(root.lake / "experiments/e1_methods/summary.parquet").write_parquet(tmp))
    return {"root": root, "drop_id": drop_id, "sha256": sha256, "crr": crr_card, "bc": bc_card, "study": study,
            "dataset": ds}
