"""The paper's section 5 as assets: each experiment is a set of SUMO runs through the evaluation
harness with the registered policies (their versions are the assets' inputs), sized by the profile,
written to `lake/experiments/<name>/`, with its report section's figures in the metadata."""


import dataclasses

import dagster as dg
import polars as pl

from ilsg_assets.defs.automation import CHAIN
from ilsg_assets.defs.ingest.assets import DROP_MANIFEST, RAW_SIGNAL_TIMING, RAW_TRAJECTORIES
from ilsg_assets.defs.mdp.assets import MDP_DATASET
from ilsg_assets.defs.mdp.resources import MdpResource
from ilsg_assets.defs.resources import IlsgResource
from pipelines import experiments as X
from pipelines.evaluation import evaluate

GROUP = "experiments"
#: E3/E4 rebuild their MDPs from every drop's raw partitions: those are their inputs too.
VARIANT_INPUTS = [MDP_DATASET, RAW_TRAJECTORIES, RAW_SIGNAL_TIMING, DROP_MANIFEST]
POLICY_INPUTS = X.POLICY_ASSETS


def _evaluate(context, ilsg: IlsgResource, specs, what: str):
    root, prof = ilsg.root(), ilsg.get_profile()
    context.log.info(f"{what}: {len(specs)} SUMO episodes of {prof.eval_duration_s:g} s in {prof.eval_workers} workers")
    step = max(1, len(specs) // 10)

    def progress(done, total):
        if done % step == 0 or done == total:
            context.log.info(f"{what}: {done}/{total} episodes")

    return evaluate(specs, root, workers=prof.eval_workers, progress=progress)


def _section_metadata(section) -> dict:
    """The section with its figures embedded (once), the figure files, table sizes and gaps."""
    meta = {f"{fig}_path": dg.MetadataValue.path(str(path)) for fig, path in section.figures.items()}
    meta["report_section"] = dg.MetadataValue.md(section.markdown_inline())
    for table, df in section.tables.items():
        meta[f"{table}_rows"] = df.height
    if section.gaps:
        meta["gaps"] = dg.MetadataValue.md("\n".join(f"- {g}" for g in section.gaps))
    return meta


def _finish(context, ilsg: IlsgResource, name: str, run: dict, result=None, tables=None) -> dg.MaterializeResult:
    from pipelines import reports

    root, prof = ilsg.root(), ilsg.get_profile()
    out = X.write_experiment(root, name, {"profile": prof.name, **run}, result, tables)
    meta = {"path": dg.MetadataValue.path(str(out)), "profile": prof.name,
            "run": dg.MetadataValue.json({k: v for k, v in run.items() if k != "scenario"})}
    if result is not None:
        meta["dagster/row_count"] = result.steps.height
        meta["episodes"] = result.decisions.height
        meta["collisions"] = result.collisions.height
    try:
        section = getattr(reports, f"report_{name.split('_')[0]}")(out, root.reports / name)
        meta.update(_section_metadata(section))
    except Exception as e:  # the runs are kept even when a figure fails; the report asset retries
        context.log.warning(f"{name}: report section failed: {e!r}")
    return dg.MaterializeResult(metadata=meta)


def _champion(ilsg: IlsgResource) -> str:
    """The CRR the experiments evaluate: the champion (the gate decides who that is)."""
    from models.registry import Registry

    champion = Registry(ilsg.root()).aliases().get("champion")
    if champion is None:
        raise dg.Failure("no champion in the registry: the champion_gate check has not promoted a CRR yet")
    return champion


def _zone(ilsg: IlsgResource) -> dict:
    """The control zone of the dataset the policies learned from: every method of every
    experiment is driven and measured there (`pipelines.support`)."""
    from pipelines.dataset import read_manifest

    return read_manifest(ilsg.root())["control_zone"]


def _scenario(prof, zone: dict) -> dict:
    return X.base_scenario(prof, zone["start_m"]).as_dict()


@dg.asset(group_name=GROUP, kinds={"sumo"}, automation_condition=CHAIN, pool="sumo",
          ins={k: dg.AssetIn(k) for k in POLICY_INPUTS})
def e1_methods(context: dg.AssetExecutionContext, ilsg: IlsgResource, crr_policy: dict, bc_policy: dict,
               bcq_policy: dict, td3_policy: dict) -> dg.MaterializeResult:
    """E1: CRR against BC, BCQ, TD3, MPC, GLOSA and plain IDM at MPR 1 (Table 4, Figs. 6–7)."""
    prof = ilsg.get_profile()
    versions = {p["algorithm"]: p["version"] for p in (crr_policy, bc_policy, bcq_policy, td3_policy)}
    versions["crr"] = _champion(ilsg)
    methods = X.controllers(versions)
    zone = _zone(ilsg)
    result = _evaluate(context, ilsg, X.e1_specs(prof, versions, zone["start_m"]), "E1")
    run = {"scenario": _scenario(prof, zone), "control_zone": zone, "seeds": prof.eval_seeds, "mprs": [1.0],
           "volumes": ["medium"],
           "methods": {m: {"controller": c, "model_version": versions.get(m)} for m, c in methods.items()}}
    return _finish(context, ilsg, "e1_methods", run, result)


@dg.asset(group_name=GROUP, kinds={"sumo"}, automation_condition=CHAIN, pool="sumo")
def e2_mixed_traffic(context: dg.AssetExecutionContext, ilsg: IlsgResource, crr_policy: dict) -> dg.MaterializeResult:
    """E2: CRR over market penetration × volume; CAVs and HDVs apart (Figs. 8–9)."""
    prof, champion, zone = ilsg.get_profile(), _champion(ilsg), _zone(ilsg)
    result = _evaluate(context, ilsg, X.e2_specs(prof, champion, zone["start_m"]), "E2")
    run = {"scenario": _scenario(prof, zone), "control_zone": zone, "seeds": prof.eval_seeds, "mprs": list(prof.mprs),
           "volumes": list(prof.volumes),
           "methods": {"crr": {"controller": f"policy:{champion}", "model_version": champion}}}
    return _finish(context, ilsg, "e2_mixed_traffic", run, result)


def _retrain_variants(context, ilsg: IlsgResource, mdp: MdpResource,
                      variants: dict[str, dict]) -> dict[str, dict]:
    """One CRR per variant MDP (built from the drops' raw partitions), the champion's hyperparameters,
    registered with its variant dataset; returns variant → {mdp_variant, w1, w2, w3, model_version}."""
    from models.crr import CRR, CRRConfig
    from models.data import training_split
    from models.registry import Registry
    from models.training import train_offline
    from pipelines.dataset import build_dataset, variant_table, write_dataset
    from pipelines.ingest import DropMeta
    from pipelines.lake import partitions, read_partition
    from pipelines.mdp import build_transitions

    root, prof = ilsg.root(), ilsg.get_profile()
    reg = Registry(root)
    champion = reg.card(_champion(ilsg))
    params = {k: v for k, v in champion["hyperparameters"].items() if k not in ("seeds", "device")}
    params["hidden"] = tuple(params["hidden"])
    registered = set(context.instance.get_dynamic_partitions("drops"))
    drops = [d for d in partitions(root, "mdp_transitions") if d in registered]
    raw = {}
    for d in drops:
        manifest = read_partition(root, "drop_manifest", d)
        raw[d] = (read_partition(root, "raw_trajectories", d), read_partition(root, "raw_signal_timing", d),
                  DropMeta.from_manifest(manifest),
                  DropMeta.file_hashes(manifest))
    base_cfg = mdp.config()
    out = {}
    for i, (name, v) in enumerate(variants.items(), 1):
        cfg = dataclasses.replace(base_cfg, reward=dataclasses.replace(base_cfg.reward, w1=v["w1"], w2=v["w2"],
                                                                        w3=v["w3"])).variant(v["mdp_variant"])
        parts = {d: build_transitions(t, s, meta, cfg).transitions for d, (t, s, meta, _) in raw.items()}
        ds = build_dataset(parts, {d: h for d, (*_, h) in raw.items()}, cfg, prof.name)
        write_dataset(root, ds, variant_table(name))
        data = training_split(ds)
        model = CRR(CRRConfig(seeds=tuple(range(prof.train_seeds)), **params), data.inputs)
        run = train_offline(model, data, prof.ablation_train_steps, 1, 0)
        card = reg.register(model, dataset_manifest=ds.manifest, history=run.history, profile=prof.name,
                            optuna=champion.get("optuna"), evaluation_curve=run.evaluation_curve)
        out[name] = {**v, "model_version": card["version"], "dataset_id": ds.dataset_id}
        context.log.info(f"[{i}/{len(variants)}] variant {name}: {data.n:,} transitions, "
                         f"features {','.join(data.features)} -> {card['version']}")
    return out


def _variant_experiment(context, ilsg: IlsgResource, mdp: MdpResource, name: str,
                        variants: dict[str, dict]) -> dg.MaterializeResult:
    """E3/E4: retrain one CRR per variant, evaluate each, write the experiment."""
    prof, zone = ilsg.get_profile(), _zone(ilsg)
    variants = _retrain_variants(context, ilsg, mdp, variants)
    specs = X.variant_specs(prof, {k: v["model_version"] for k, v in variants.items()}, zone["start_m"])
    result = _evaluate(context, ilsg, specs, name.split("_")[0].upper())
    run = {"scenario": _scenario(prof, zone), "control_zone": zone, "seeds": prof.eval_seeds, "variants": variants,
           "train_steps": prof.ablation_train_steps,
           "methods": {"crr": {"controller": "policy:<variant>", "model_version": None}}}
    return _finish(context, ilsg, name, run, result)


@dg.asset(group_name=GROUP, kinds={"sumo", "pytorch"}, automation_condition=CHAIN, pool="sumo", deps=VARIANT_INPUTS)
def e3_ablations(context: dg.AssetExecutionContext, ilsg: IlsgResource, mdp: MdpResource,
                 crr_policy: dict) -> dg.MaterializeResult:
    """E3: CRR retrained without relative velocity, SPaT, the jerk term or the slow-speed penalty (Fig. 10)."""
    base = mdp.config().reward
    variants = {name: {"mdp_variant": name, "w1": base.w1, "w2": base.w2, "w3": base.w3} for name in X.ABLATIONS}
    return _variant_experiment(context, ilsg, mdp, "e3_ablations", variants)


@dg.asset(group_name=GROUP, kinds={"sumo", "pytorch"}, automation_condition=CHAIN, pool="sumo", deps=VARIANT_INPUTS)
def e4_reward_weights(context: dg.AssetExecutionContext, ilsg: IlsgResource, mdp: MdpResource,
                      crr_policy: dict) -> dg.MaterializeResult:
    """E4: CRR retrained over the grid of the paper's weight1 (TTC and jerk) × weight2 (distance) (Fig. 11)."""
    variants = {name: {"mdp_variant": "full", **w} for name, w in X.weight_grid(ilsg.get_profile()).items()}
    return _variant_experiment(context, ilsg, mdp, "e4_reward_weights", variants)


@dg.asset(group_name=GROUP, kinds={"sumo"}, automation_condition=CHAIN, pool="sumo")
def e5_robustness(context: dg.AssetExecutionContext, ilsg: IlsgResource, crr_policy: dict) -> dg.MaterializeResult:
    """E5: the champion under V2V loss, V2I loss, delay, packet loss and sensor noise (Table 5)."""
    prof, champion, zone = ilsg.get_profile(), _champion(ilsg), _zone(ilsg)
    result = _evaluate(context, ilsg, X.e5_specs(prof, champion, zone["start_m"]), "E5")
    run = {"scenario": _scenario(prof, zone), "control_zone": zone, "seeds": prof.eval_seeds,
           "faults": {name: f.as_dict() for name, f in X.faults(prof).items()},
           "methods": {"crr": {"controller": f"policy:{champion}", "model_version": champion}}}
    return _finish(context, ilsg, "e5_robustness", run, result)


@dg.asset(group_name=GROUP, kinds={"pytorch"}, automation_condition=CHAIN, pool="sumo", deps=[MDP_DATASET])
def e6_decision_time(context: dg.AssetExecutionContext, ilsg: IlsgResource, crr_policy: dict) -> dg.MaterializeResult:
    """E6: time per decision, CRR against MPC, over states sampled from the dataset's validation split."""
    import numpy as np

    from pipelines import features as F
    from pipelines.controllers import make_controller
    from pipelines.dataset import read_dataset

    root, prof = ilsg.root(), ilsg.get_profile()
    ds = read_dataset(root)
    pool = ds.transitions.filter(pl.col("split") == "validation")
    pool = pool if pool.height else ds.transitions
    idx = np.random.default_rng(0).integers(0, pool.height, prof.decision_samples)
    states = pool.select(F.STATE_NAMES).to_numpy()[idx].astype(np.float64)
    champion = _champion(ilsg)
    methods = {"crr": f"policy:{champion}", "mpc": "mpc"}
    context.log.info(f"E6: {len(states):,} decisions per method")
    times = X.time_decisions({m: make_controller(c, root) for m, c in methods.items()}, states)
    summary = times.group_by("method").agg(pl.col("time_ms").mean().alias("mean_ms"),
                                           pl.col("time_ms").median().alias("median_ms"),
                                           pl.col("time_ms").quantile(0.95).alias("p95_ms")).sort("method")
    for r in summary.iter_rows(named=True):
        context.log.info(f"E6 {r['method']}: mean {r['mean_ms']:.3f} ms, p95 {r['p95_ms']:.3f} ms")
    run = {"decisions": int(len(states)), "dataset_id": ds.dataset_id, "control_zone": ds.manifest.get("control_zone"),
           "methods": {m: {"controller": c, "model_version": champion if m == "crr" else None}
                       for m, c in methods.items()}}
    return _finish(context, ilsg, "e6_decision_time", run, tables={"decision_times": times})
