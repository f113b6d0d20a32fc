"""E3, ablations (paper §5.4.1): CRR retrained without relative velocity (RelVel−), without SPaT
(SPaT−), without the jerk term (Jerk−) or the low-speed penalty (SlowPen−), beside the full MDP,
each a registered version; its report: box plots of TTC, jerk and headway per variant (Fig. 10)."""

from __future__ import annotations

from pathlib import Path

import polars as pl

from pipelines.drops.mdp import VARIANTS
from pipelines.experiments.common import Experiment, Inputs, Outcome
from pipelines.experiments.driving import law_driven_text, marked, not_driving, not_driving_text
from pipelines.experiments.variants import retraining_text, run_variants, variants_info
from pipelines.reports import parts, plots
from pipelines.reports.document import Builder, Experiment as Results, Section
from pipelines.reports.tables import DRIVING_METRICS, fmt, fmt_ci, markdown_table, seed_table

NAME = "e3_ablations"
#: The ablated MDPs, the full one first as the reference, and how the figures name them (Fig. 10).
ABLATIONS = VARIANTS
ABLATION_LABELS = {"full": "Full", "relvel_minus": "RelVel−", "spat_minus": "SPaT−",
                   "jerk_minus": "Jerk−", "slowpen_minus": "SlowPen−"}

def retrained_variants(inputs: Inputs) -> dict[str, dict]:
    """The CRRs E3 retrains: one per ablated MDP, each with the dataset's reward weights."""
    base = inputs.mdp.reward
    return {v: {"mdp_variant": v, "w1": base.w1, "w2": base.w2, "w3": base.w3} for v in ABLATIONS}

def run(inputs: Inputs) -> Outcome:
    return run_variants(inputs, NAME, retrained_variants(inputs))

def report(exp_dir: Path, out_dir: Path, report_dir: Path | None = None) -> Section:
    """E3, ablations (paper §5.4.1): box plots of TTC, jerk and headway per retrained variant (Fig. 10)."""
    exp = Results.open(exp_dir)
    b = Builder(exp.name, "E3 — ablations (Fig. 10)", out_dir, report_dir, exp.gaps)
    b.text(parts.run_summary(exp))
    b.text(retraining_text(exp))
    info = variants_info(exp)
    episodes = exp.read("episodes")
    table = None if episodes is None else seed_table(
        episodes, ["variant"], [*DRIVING_METRICS, "ttc_mean", "jerk_mean", "time_headway_mean", "near_miss_2s",
                                "collisions"])
    stalled = set() if table is None else not_driving(table, "variant", "full")  # {(variant,)}
    stalled_variants = {v for (v,) in stalled}
    steps = exp.read("steps", ["method", "variant", *parts.SAFETY], where=pl.col("is_cav"))
    present = steps["variant"].unique().to_list() if steps is not None else []
    order = [v for v in ABLATION_LABELS if v in present] + sorted(v for v in present if v not in ABLATION_LABELS)
    if steps is not None and steps.height:
        if steps["method"].n_unique() > 1:
            b.gap(f"several methods in one ablation run ({', '.join(sorted(steps['method'].unique()))}): pooled per variant")
        samples = parts.step_samples(steps, "variant", order, b, "variant")
        b.figure("ablation_boxes", plots.box_panels(samples, parts.SAFETY, "Ablations: TTC, jerk and time headway (CAVs)",
                                                    ABLATION_LABELS, stalled_variants),
                 "Fig. 10 — box plots per ablation (all CAV steps of all seeds; boxes: quartiles and median, "
                 "whiskers 1.5 × IQR, outliers not drawn). RelVel−: no leader speed/acceleration features; "
                 "SPaT−: no signal features; Jerk−: no jerk penalty; SlowPen−: no low-speed penalty."
                 + (" Pale, hatched boxes under a red label: the variant does not drive (its CAVs stall or creep "
                    "against the full model's), so its boxes are not a result." if stalled else ""),
                 "ablation box plots")
        quant = steps.group_by("variant").agg(
            *[e for m in parts.SAFETY for e in (
                parts.capped(m).median().alias(f"{m}_median"), parts.capped(m).quantile(0.25).alias(f"{m}_q25"),
                parts.capped(m).quantile(0.75).alias(f"{m}_q75"))])
    else:
        quant = None
        if steps is not None:
            b.gap("steps.parquet holds no CAV step: no box plots")
    if "full" not in present and present:
        b.gap("no `full` variant: the ablations have nothing to be compared with")
    if table is not None:
        if quant is not None:
            table = table.join(quant, on="variant", how="left")
        table = table.with_columns(
            pl.col("variant").replace_strict({v: info.get(v, {}).get("mdp_variant") for v in table["variant"]},
                                             default=None, return_dtype=pl.String).alias("mdp_variant"),
            pl.col("variant").replace_strict({v: info.get(v, {}).get("model_version") for v in table["variant"]},
                                             default=None, return_dtype=pl.String).alias("model_version"),
        ).sort(pl.col("variant").map_elements(lambda v: order.index(v) if v in order else len(order),
                                              return_dtype=pl.Int64))
        rows = []
        for r in table.iter_rows(named=True):
            rows.append([marked(ABLATION_LABELS.get(r["variant"], r["variant"]), r["variant"] in stalled_variants),
                         f"`{r['model_version'] or '–'}`", r["seeds"],
                         *parts.driving_cells(r), *[f"{fmt_ci(r, f'{m}_mean')}; median {_median_iqr(r, m)}" for m in parts.SAFETY]])
        if stalled:
            b.text(not_driving_text(table, "variant", "full", stalled, reference_label="Full",
                                    against="the full model", labels=ABLATION_LABELS))
        if law := law_driven_text(table, "variant", "full", stalled, reference_label="Full", labels=ABLATION_LABELS):
            b.text(law)
        b.table("ablations", table, "**Per variant**: mean over seeds [95 % t-interval]; median (interquartile "
                "range) over all CAV steps.\n\n" + markdown_table(
                    ["variant", "model version", "seeds", *parts.DRIVING_HEADER, "TTC [s]", "jerk [m/s³]", "TH [s]"], rows))
        parts.one_seed_note(table, b, "E3")
    return b.section()


def _median_iqr(r: dict, m: str) -> str:
    if r.get(f"{m}_median") is None:
        return "–"
    return f"{fmt(r[f'{m}_median'], 2)} ({fmt(r[f'{m}_q25'], 2)}–{fmt(r[f'{m}_q75'], 2)})"


EXPERIMENT = Experiment(NAME, "E3 — ablations (Fig. 10)", run, report)
