"""What E3 (ablations) and E4 (reward weights) share: a CRR retrained per variant of the MDP —
the dataset's own drops rebuilt under the variant's config from their raw lake partitions, the
champion's hyperparameters, the one training recipe, all variants trained as one ensemble — each
registered as its own version with its variant dataset, then all evaluated in the same SUMO runs."""

from __future__ import annotations

import dataclasses
from dataclasses import replace

from models.registry import Registry
from pipelines.drops.dataset import build_dataset, variant_table, write_dataset
from pipelines.drops.ingest import DropMeta
from pipelines.drops.mdp import build_transitions
from pipelines.evaluation.runs import EpisodeSpec
from pipelines.experiments.common import Inputs, Outcome, finish, run_episodes
from pipelines.lake import DROP_MANIFEST, RAW_SIGNAL_TIMING, RAW_TRAJECTORIES
from pipelines.learning.recipe import offline_variants
from pipelines.reports.document import Experiment as Results


def _raw_drops(inputs: Inputs) -> dict[str, tuple]:
    """The dataset's drops as their raw partitions' files (built from bucket by bucket, never held
    whole), signal tables, meta and file hashes."""
    out = {}
    for d in sorted(inputs.dataset.manifest["drops"]):
        manifest = DROP_MANIFEST.read(inputs.root, d)
        out[d] = (RAW_TRAJECTORIES.path(inputs.root, d), RAW_SIGNAL_TIMING.read(inputs.root, d),
                  DropMeta.from_manifest(manifest), DropMeta.file_hashes(manifest))
    return out


def has_champions_mdp(inputs: Inputs, variant: dict) -> bool:
    """Whether a variant is trained on the champion's own MDP (E3's full model, E4's cell (1, 1)):
    where the variants train as long as the champion, `Registry.find_trained` finds it as the
    champion's own training."""
    base = inputs.mdp.reward
    return variant["mdp_variant"] == "full" and (variant["w1"], variant["w2"], variant["w3"]) == (base.w1, base.w2,
                                                                                                 base.w3)


def retrain(inputs: Inputs, variants: dict[str, dict]) -> dict[str, dict]:
    """One CRR per variant (name → {mdp_variant, w1, w2, w3, …}), trained as ensembles of variants
    (`recipe.offline_variants`: each variant's members read its own features and reward); returns
    the variants with their `model_version` and `dataset_id`."""
    prof, base_cfg = inputs.profile, inputs.mdp
    champion = Registry(inputs.root).card(inputs.champion)
    params = {k: v for k, v in champion["hyperparameters"].items() if k not in ("seeds", "device")}
    params["hidden"] = tuple(params["hidden"])
    raw, datasets = _raw_drops(inputs), {}
    for name, v in variants.items():
        reward = replace(base_cfg.reward, w1=v["w1"], w2=v["w2"], w3=v["w3"])
        cfg = dataclasses.replace(base_cfg, reward=reward).variant(v["mdp_variant"])
        parts = {d: build_transitions(t, s, meta, cfg).transitions for d, (t, s, meta, _) in raw.items()}
        datasets[name] = build_dataset(parts, {d: h for d, (*_, h) in raw.items()}, cfg, prof.name,
                                       inputs.dataset.manifest.get("site"))
        write_dataset(inputs.root, datasets[name], variant_table(name))
    inputs.log(f"{len(datasets)} variant datasets built")

    def progress(k: int, n: int, rows: list[dict]) -> None:
        inputs.log(f"[{k}/{n}] ensembles trained")

    cards = offline_variants(inputs.root, prof, datasets, params=params, optuna=champion.get("optuna"),
                             steps=prof.ablation_train_steps, progress=progress, log=inputs.log)
    out = {}
    for i, (name, v) in enumerate(variants.items(), 1):
        ds, card = datasets[name], cards[name]
        out[name] = {**v, "model_version": card["version"], "dataset_id": ds.dataset_id,
                     "reused": bool(card.get("reused"))}
        inputs.log(f"[{i}/{len(variants)}] variant {name}: features {','.join(ds.manifest['state_features'])} "
                   f"-> {card['version']}")
    return out


def specs(inputs: Inputs, variants: dict[str, dict]) -> list[EpisodeSpec]:
    """One retrained CRR per variant, the variant in the results' `variant` column."""
    base = inputs.scenario()
    return [EpisodeSpec(f"policy:{v['model_version']}", replace(base, seed=s, variant=name), label="crr")
            for name, v in variants.items() for s in range(inputs.profile.eval_seeds)]


def run_variants(inputs: Inputs, name: str, variants: dict[str, dict]) -> Outcome:
    """Retrain every variant, evaluate them all in the same runs, write the experiment."""
    trained = retrain(inputs, variants)
    result = run_episodes(inputs, specs(inputs, trained), name.split("_")[0].upper())
    return finish(inputs, name, {"variants": trained, "train_steps": inputs.profile.ablation_train_steps,
                                 "champion_steps": Registry(inputs.root).card(inputs.champion).get("steps"),
                                 "methods": {"crr": {"controller": "policy:<variant>", "model_version": None}}},
                  result)


def variants_info(exp: Results) -> dict[str, dict]:
    return exp.run.get("variants") or {}


def retraining_text(exp: Results) -> str:
    """How long the variants trained, beside the champion whose hyperparameters they take: they
    are compared with each other (the reference variant retrained the same way), not with it."""
    steps, champion = exp.run.get("train_steps"), exp.run.get("champion_steps")
    if steps is None:
        return ""
    text = (f"Every variant is a CRR retrained for {steps:,} gradient steps (the profile's `ablation_train_steps`) "
            "with the champion's hyperparameters, its reference variant among them, so the variants are compared "
            "with each other at the same training length")
    if champion is not None and champion != steps:
        text += f"; the champion itself trained {champion:,} steps"
    text += "."
    reused = {n: v["model_version"] for n, v in (exp.run.get("variants") or {}).items() if v.get("reused")}
    if reused:
        text += (" Already trained to the same spec (dataset, hyperparameters, seeds, steps, precision and training "
                 "code), so not trained again: " + ", ".join(f"{n} is `{m}`" for n, m in reused.items()) + ".")
    return text
