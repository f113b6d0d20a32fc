"""The training report (paper Fig. 5) from model cards: return, TTC, jerk, reached share and zone
travel time per epoch with the spread over seeds as a band, and the losses."""

from __future__ import annotations

from pathlib import Path

import polars as pl

from pipelines.reports import plots
from pipelines.reports.document import Builder, Section
from pipelines.reports.tables import fmt, markdown_table

_EVAL_METRICS = ["return", "ttc_mean", "jerk_mean", "reached_share", "travel_time_mean"]


def report_training(cards: list[dict], out_dir: Path, report_dir: Path | None = None) -> Section:
    """Training curves (paper Fig. 5) from registry cards: return, TTC and jerk per epoch with the
    spread over seeds as a band, and the losses."""
    b = Builder("training", "Training curves (Fig. 5)", out_dir, report_dir)
    if not cards:
        b.gap("no model card given: no training curve")
        return b.section()
    b.text("Model versions: " + ", ".join(f"`{c.get('version', '?')}` ({c.get('algorithm', '?')})" for c in cards) + ".")
    evals, losses, finals = [], {}, []
    for c in cards:
        label = str(c.get("version") or c.get("algorithm") or f"card {len(losses) + 1}")
        curve = c.get("evaluation_curve") or []
        if curve:
            df = pl.DataFrame(curve, infer_schema_length=None)
            have = [m for m in _EVAL_METRICS if m in df.columns]
            agg = df.group_by("step").agg(
                pl.len().alias("runs"),
                *[e for m in have for e in (pl.col(m).cast(pl.Float64).mean().alias(m),
                                            pl.col(m).cast(pl.Float64).std().alias(f"_{m}_sd"))]).sort("step")
            agg = agg.with_columns(
                *[e for m in have for e in ((pl.col(m) - pl.col(f"_{m}_sd")).alias(f"{m}_lo"),
                                            (pl.col(m) + pl.col(f"_{m}_sd")).alias(f"{m}_hi"))],
                *[pl.lit(None, dtype=pl.Float64).alias(m) for m in _EVAL_METRICS if m not in have],
            ).drop([f"_{m}_sd" for m in have]).with_columns(pl.lit(label).alias("version"))
            evals.append(agg.select("version", "step", "runs", pl.exclude("version", "step", "runs")))
            last = agg.row(-1, named=True)
            finals.append({"version": label, "algorithm": c.get("algorithm"), "step": last["step"], "runs": last["runs"],
                           **{m: last.get(m) for m in _EVAL_METRICS}})
        else:
            b.gap(f"`{label}`: its card has no evaluation curve (return, TTC and jerk per epoch)")
        rows = c.get("training_curve") or []
        if rows:
            df = pl.DataFrame(rows, infer_schema_length=None)
            if "step" in df.columns:
                losses[label] = df.select("step", *[k for k in df.columns if k != "step" and df[k].dtype.is_numeric()])
        else:
            b.gap(f"`{label}`: its card has no training losses")
    if evals:
        data = pl.concat(evals, how="diagonal_relaxed")
        b.figure("training_curves", plots.line_panels(
            data, "step", "version", _EVAL_METRICS,
            "Average return, TTC, jerk, reached share and zone travel time during training", "gradient step",
            band_label="± one standard deviation over seeds and ensemble members",
            series_order=[e["version"][0] for e in evals], palette=_version_colours(cards)),
            "Fig. 5 — average return, mean TTC and mean |jerk| of the policy evaluated after each epoch "
            "(solid: mean; shaded: ± one standard deviation over the seeds, as in the paper), with the share of "
            "episodes that reach the stop line and the zone travel time beside them (the episodes start where "
            "the data does, at the control zone): a curve that improves its TTC by not driving shows here.",
            "training curves")
        single = data.filter(pl.col("runs") < 2)["version"].unique().to_list()
        if single:
            b.gap(f"{', '.join(single)}: one run per epoch, so no band")
        b.table("training_curves", data)
        fin = pl.DataFrame(finals)
        b.table("training_final", fin, "**Last evaluation per model version.**\n\n" + markdown_table(
            ["version", "algorithm", "step", "runs", "return", "TTC mean [s]", "jerk mean [m/s³]", "reached line",
             "zone travel time [s]"],
            [[f"`{r['version']}`", r["algorithm"], r["step"], r["runs"], fmt(r["return"], 2), fmt(r["ttc_mean"]),
              fmt(r["jerk_mean"]), fmt(r["reached_share"], 3, True), fmt(r["travel_time_mean"], 1)]
             for r in fin.iter_rows(named=True)]))
    if losses:
        b.figure("training_losses", plots.loss_panels(losses, "Training losses"),
                 "Training losses per model version over gradient steps (log scale where all are positive).",
                 "training losses")
    return b.section()


def _version_colours(cards: list[dict]) -> dict[str, str]:
    """Each algorithm's first version in the algorithm's colour, later ones in the extra colours."""
    algos = plots.colours(plots.ordered({str(c.get("algorithm")) for c in cards}))
    seen, out = set(), {}
    extra = iter(plots.colours([f"_{i}" for i in range(len(cards) + len(algos))]).values())
    for c in cards:
        a, v = str(c.get("algorithm")), str(c.get("version") or c.get("algorithm"))
        out[v] = algos[a] if a not in seen else next(extra)
        seen.add(a)
    return out
