"""The paper's section 5 as experiments: which SUMO runs each one is, sized by the profile, and
where its results live (`lake/experiments/<name>/`: the evaluation tables and `run.json`).

- e1_methods: every method at MPR 1, medium volume (Table 4, Figs. 6–7).
- e2_mixed_traffic: CRR over MPR × volume; CAVs and HDVs apart (Figs. 8–9).
- e3_ablations: CRR retrained on each ablated MDP (Fig. 10).
- e4_reward_weights: CRR retrained over the w1 × w2 grid (Fig. 11).
- e5_robustness: the champion under each communication fault (Table 5).
- e6_decision_time: CRR against MPC over sampled decisions (the paper's §5.6).
"""

from __future__ import annotations

import json
import time
from dataclasses import replace
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import polars as pl

from pipelines.atomic import write_atomic, write_text_atomic
from pipelines.evaluation import EpisodeSpec, EvaluationResult, scenario_grid, write_evaluation
from pipelines.faults import FaultConfig
from pipelines.mdp import VARIANTS
from pipelines.paths import DataRoot, code_version
from pipelines.profiles import Profile
from pipelines.rewards import paper_weights
from pipelines.scenario import ScenarioConfig

EXPERIMENTS = ("e1_methods", "e2_mixed_traffic", "e3_ablations", "e4_reward_weights", "e5_robustness",
               "e6_decision_time")
#: E1's methods in the order of the paper's Table 4; learned ones run as `policy:VERSION`.
METHODS = ("crr", "bc", "bcq", "td3", "mpc", "glosa", "idm")
LEARNED = ("crr", "bc", "bcq", "td3")
#: The assets that train them (`<method>_policy`), each passing {version, …} on.
POLICY_ASSETS = tuple(f"{m}_policy" for m in LEARNED)
#: E3: the ablated MDPs, the full one first as the reference.
ABLATIONS = VARIANTS


def experiment_dir(root: DataRoot, name: str) -> Path:
    return root.lake / "experiments" / name


def base_scenario(profile: Profile, zone_start_m: float | None = None) -> ScenarioConfig:
    """Every experiment's episode: the profile's duration and warm-up, the control zone of the
    policies' data (`pipelines.support`; None: the site's field of view), and E1's and the gate's
    MPR 1 at medium volume. Every method of an experiment is measured over the same zone."""
    return ScenarioConfig(duration_s=profile.eval_duration_s, warmup_s=profile.eval_warmup_s,
                          zone_start_m=zone_start_m)


def controllers(versions: dict[str, str]) -> dict[str, str]:
    """label → controller for E1: registered versions for the learned methods, the rest by name."""
    return {m: (f"policy:{versions[m]}" if m in LEARNED else m) for m in METHODS if m in versions or m not in LEARNED}


def e1_specs(profile: Profile, versions: dict[str, str], zone_start_m: float | None = None) -> list[EpisodeSpec]:
    return scenario_grid(controllers(versions), [1.0], ["medium"], profile.eval_seeds,
                         base_scenario(profile, zone_start_m))


def e2_specs(profile: Profile, crr_version: str, zone_start_m: float | None = None) -> list[EpisodeSpec]:
    return scenario_grid({"crr": f"policy:{crr_version}"}, list(profile.mprs), list(profile.volumes),
                         profile.eval_seeds, base_scenario(profile, zone_start_m))


def variant_specs(profile: Profile, variants: dict[str, str], zone_start_m: float | None = None) -> list[EpisodeSpec]:
    """E3/E4: one retrained CRR per variant (name → version), the variant in the results' `variant`."""
    base = base_scenario(profile, zone_start_m)
    return [EpisodeSpec(f"policy:{version}", replace(base, seed=s, variant=name), label="crr")
            for name, version in variants.items() for s in range(profile.eval_seeds)]


def weight_grid(profile: Profile) -> dict[str, dict[str, float]]:
    """E4's variants: name → the paper's weight1 (TTC and jerk) and weight2 (distance), and the
    RewardConfig weights w1–w3 they map to (`rewards.paper_weights`)."""
    return {f"weight1={a:g},weight2={b:g}": {"weight1": a, "weight2": b, **paper_weights(a, b)}
            for a in profile.reward_weights for b in profile.reward_weights}


def faults(profile: Profile) -> dict[str, FaultConfig]:
    """E5: no fault, the paper's V2V and V2I loss, and the delay, packet-loss and noise sweeps."""
    out = [FaultConfig(), FaultConfig(v2v_loss=True), FaultConfig(v2i_loss=True)]
    out += [FaultConfig(delay_steps=k) for k in profile.delay_sweep]
    out += [FaultConfig(packet_loss=p) for p in profile.packet_loss_sweep]
    out += [FaultConfig(noise_std=s) for s in profile.noise_sweep]
    return {f.name: f for f in out}


def e5_specs(profile: Profile, champion: str, zone_start_m: float | None = None) -> list[EpisodeSpec]:
    base = base_scenario(profile, zone_start_m)
    return [EpisodeSpec(f"policy:{champion}", replace(base, seed=s), fault, label="crr")
            for fault in faults(profile).values() for s in range(profile.eval_seeds)]


def time_decisions(method_controllers: dict[str, object], states: np.ndarray) -> pl.DataFrame:
    """E6: wall time of each decision, one state at a time as a vehicle would ask (batch of one)."""
    rows = []
    for label, ctl in method_controllers.items():
        ctl.reset(0)
        ids = ["veh0"]
        ctl.act(states[:1], ids)  # warm-up: the first QP builds its solver, the first policy call allocates
        for k, s in enumerate(states):
            t0 = time.perf_counter()
            ctl.act(s[None, :], ids)
            rows.append({"method": label, "decision": k, "time_ms": (time.perf_counter() - t0) * 1e3})
    return pl.DataFrame(rows, schema={"method": pl.String, "decision": pl.Int64, "time_ms": pl.Float64})


def write_experiment(root: DataRoot, name: str, run: dict, result: EvaluationResult | None = None,
                     tables: dict[str, pl.DataFrame] | None = None) -> Path:
    """The experiment's tables (each atomically), then run.json last: a reader that finds run.json
    finds a complete experiment. A re-run replaces everything."""
    out = experiment_dir(root, name)
    if result is not None:
        write_evaluation(out, result)
    for table, df in (tables or {}).items():
        write_atomic(out / f"{table}.parquet", lambda tmp, df=df: df.write_parquet(tmp))
    meta = {"experiment": name, "code_version": code_version(),
            "created_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"), **run}
    write_text_atomic(out / "run.json", json.dumps(meta, indent=2, sort_keys=True, default=str))
    return out


def read_run(root: DataRoot, name: str) -> dict:
    path = experiment_dir(root, name) / "run.json"
    if not path.exists():
        raise FileNotFoundError(f"experiment {name} has not run: no {path}")
    return json.loads(path.read_text())
