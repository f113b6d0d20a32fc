"""E4, reward weights (paper §5.4.1): CRR retrained over the grid of the paper's weight1 (the TTC and
jerk terms) × weight2 (the distance term), each a registered version; its report: heat maps of TTC
and jerk over the grid (Fig. 11)."""

from __future__ import annotations

from pathlib import Path

import polars as pl

import numpy as np

from pipelines.experiments.common import Experiment, Inputs, Outcome
from pipelines.experiments.driving import law_driven_text, marked, not_driving, not_driving_text
from pipelines.experiments.variants import retraining_text, run_variants, variants_info
from pipelines.profiles import Profile
from pipelines.reports import parts, plots
from pipelines.reports.document import Builder, Experiment as Results, Section
from pipelines.reports.tables import DRIVING_METRICS, fmt, fmt_ci, markdown_table, seed_table
from pipelines.rewards import paper_weights

NAME = "e4_reward_weights"


def weight_grid(profile: Profile) -> dict[str, dict[str, float]]:
    """The variants: name → the paper's weight1 (TTC and jerk) and weight2 (distance), and the
    RewardConfig weights w1–w3 they map to (`rewards.paper_weights`)."""
    return {f"weight1={a:g},weight2={b:g}": {"weight1": a, "weight2": b, **paper_weights(a, b)}
            for a in profile.reward_weights for b in profile.reward_weights}

def retrained_variants(inputs: Inputs) -> dict[str, dict]:
    """The CRRs E4 retrains: one per weight cell, on the full MDP."""
    return {name: {"mdp_variant": "full", **w} for name, w in weight_grid(inputs.profile).items()}

def run(inputs: Inputs) -> Outcome:
    return run_variants(inputs, NAME, retrained_variants(inputs))

def report(exp_dir: Path, out_dir: Path, report_dir: Path | None = None) -> Section:
    """E4, reward weights (paper §5.4.1): heat maps of TTC and jerk over weight1 × weight2 (Fig. 11)."""
    exp = Results.open(exp_dir)
    b = Builder(exp.name, "E4 — reward weights (Fig. 11)", out_dir, report_dir, exp.gaps)
    b.text(parts.run_summary(exp))
    b.text(retraining_text(exp))
    b.text("weight1 weighs the TTC and jerk terms (RewardConfig w3 and w2), weight2 the distance travelled (w1) "
           "(paper §5.4.1); "
           "each cell is one policy retrained with those weights.")
    info = variants_info(exp)
    if not info:
        b.gap("run.json lists no `variants` with their weights: no heat map can be placed")
    episodes = exp.read("episodes")
    if episodes is None:
        return b.section()
    table = seed_table(episodes, ["variant"], [*DRIVING_METRICS, "ttc_mean", "jerk_mean", "time_headway_mean",
                                               "near_miss_2s", "collisions"])
    # The paper's weight1 (TTC and jerk) and weight2 (distance) place a cell; w1–w3 are the
    # RewardConfig weights they map to (pipelines.rewards.paper_weights), shown in the table.
    weights = pl.DataFrame([{"variant": k, "weight1": parts.num(v.get("weight1")), "weight2": parts.num(v.get("weight2")),
                             "w1": parts.num(v.get("w1")), "w2": parts.num(v.get("w2")), "w3": parts.num(v.get("w3")),
                             "model_version": v.get("model_version")} for k, v in info.items()],
                           schema={"variant": pl.String, "weight1": pl.Float64, "weight2": pl.Float64,
                                   "w1": pl.Float64, "w2": pl.Float64, "w3": pl.Float64, "model_version": pl.String})
    table = table.join(weights, on="variant", how="left").sort("weight1", "weight2", nulls_last=True)
    # The cell (1, 1) is the reference: the champion's own reward.
    reference = table.filter((pl.col("weight1") == 1.0) & (pl.col("weight2") == 1.0))["variant"].to_list()
    stalled = not_driving(table, "variant", reference[0]) if reference else set()  # {(variant,)}
    stalled_variants = {v for (v,) in stalled}
    unplaced = table.filter(pl.col("weight1").is_null() | pl.col("weight2").is_null())["variant"].to_list()
    if unplaced:
        b.gap(f"variants without weight1/weight2 in run.json, left out of the heat maps: {', '.join(unplaced)}")
    placed = table.filter(pl.col("weight1").is_not_null() & pl.col("weight2").is_not_null())
    if placed.height:
        dup = placed.group_by("weight1", "weight2").len().filter(pl.col("len") > 1)
        if dup.height:
            b.gap("several variants share a (weight1, weight2) cell: the cell shows their mean")
        cells = placed.group_by("weight1", "weight2").agg(pl.col("ttc_mean").mean(), pl.col("jerk_mean").mean())
        w1s, w2s = sorted(cells["weight1"].unique().to_list()), sorted(cells["weight2"].unique().to_list())
        grid = {m: np.full((len(w1s), len(w2s)), np.nan) for m in ("ttc_mean", "jerk_mean")}
        for r in cells.iter_rows(named=True):
            for m in grid:
                grid[m][w1s.index(r["weight1"]), w2s.index(r["weight2"])] = np.nan if r[m] is None else r[m]
        stalled_cells = {(w1s.index(r["weight1"]), w2s.index(r["weight2"]))
                         for r in placed.iter_rows(named=True) if r["variant"] in stalled_variants}
        missing = int(np.isnan(grid["ttc_mean"]).sum())
        if missing:
            b.gap(f"{missing} of {grid['ttc_mean'].size} (weight1, weight2) cells have no result (grey, 'n/a')")
        if len(w1s) * len(w2s) == 1:
            b.gap("one weight pair only: no sensitivity can be read")
        b.figure("reward_weights", plots.heatmaps(
            [("mean TTC [s]", w1s, w2s, grid["ttc_mean"], "viridis"),
             ("mean |jerk| [m/s³]", w1s, w2s, grid["jerk_mean"], "viridis_r")],
            "weight2 (distance travelled)", "weight1 (TTC and jerk)", "Reward weights: CAV TTC and jerk",
            stalled_cells),
            "Fig. 11 — mean TTC (left) and mean |jerk| (right) of the CAVs per reward-weight pair, means over "
            "seeds; brighter is better in both" + ("; a hatched cell marked 'does not drive' stalls or creeps "
                                                  "against the cell (1, 1), so its brightness is not a result."
                                                  if stalled_cells else "."), "reward-weight heat maps")
    if stalled:
        b.text(not_driving_text(table, "variant", reference[0], stalled, reference_label="cell (1, 1)",
                                against="the cell (1, 1), the champion's reward"))
    if reference and (law := law_driven_text(table, "variant", reference[0], stalled, reference_label="cell (1, 1)")):
        b.text(law)
    rows = [[marked(r["variant"], r["variant"] in stalled_variants), fmt(r["weight1"], 2), fmt(r["weight2"], 2),
             fmt(r["w1"], 2), fmt(r["w2"], 2), fmt(r["w3"], 2),
             f"`{r['model_version'] or '–'}`",
             r["seeds"], *parts.driving_cells(r), fmt_ci(r, "ttc_mean"), fmt_ci(r, "jerk_mean"), fmt_ci(r, "time_headway_mean")]
            for r in table.iter_rows(named=True)]
    b.table("reward_weights", table, "**Per weight variant** (mean over seeds [95 % t-interval]).\n\n" + markdown_table(
        ["variant", "weight1", "weight2", "w1 (distance)", "w2 (jerk)", "w3 (TTC)", "model version", "seeds",
         *parts.DRIVING_HEADER, "TTC mean [s]", "jerk mean [m/s³]", "TH mean [s]"], rows))
    parts.one_seed_note(table, b, "E4")
    return b.section()


EXPERIMENT = Experiment(NAME, "E4 — reward weights (Fig. 11)", run, report)
