"""The pieces every report section uses: the run's summary line, step metrics as the metrics
module counts them (TTC and headway capped), the samples the distributions draw, the driving cells
every table leads with, and the notes for thin inputs.

A section (each experiment's `report` in `pipelines/experiments/`, the training curves in
`pipelines/reports/training.py`) reads what its experiment wrote, writes its figures as PNG files
into its folder, and returns a `Section` whose links are relative to the report's folder; missing
or thin inputs never stop it, they are listed in its "Gaps".
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import polars as pl

from pipelines import metrics
from pipelines.reports.document import Builder, Experiment
from pipelines.reports.tables import fmt_ci, markdown_table, order_key

#: The step metrics the distributions show (ECDFs, box plots).
SAFETY = ["ttc", "jerk", "time_headway"]


def run_summary(exp: Experiment) -> str:
    r = exp.run
    bits = [f"Experiment `{exp.name}` from `{exp.path}`"]
    meta = [f"{k.replace('_', ' ')} {r[k]}" for k in ("profile", "code_version", "created_utc") if r.get(k)]
    if meta:
        bits.append("(" + ", ".join(meta) + ")")
    text = " ".join(bits) + "."
    if r.get("seeds") is not None:
        text += f" Seeds: {r['seeds']}."
    scn = r.get("scenario") or {}
    if scn:
        # The scenario's own seed is the first one; the experiment runs `seeds` of them.
        text += " Scenario: " + ", ".join(f"{k} {v}" for k, v in scn.items() if k != "seed") + "."
    zone = r.get("control_zone") or {}
    if zone.get("start_m") is not None:
        text += (f" Control zone: the last {zone['start_m']:.1f} m before the stop line (the data's support; the "
                 f"drone's field of view reaches {zone.get('site_view_m', float('nan')):.1f} m): before it SUMO's IDM "
                 "drives every vehicle, inside it the controller drives the CAVs, and every metric is measured "
                 "there.")
    methods = r.get("methods") or {}
    if methods:
        rows = [[f"`{k}`", f"`{v.get('controller', '–')}`", f"`{v.get('model_version') or '–'}`"]
                for k, v in sorted(methods.items(), key=lambda kv: order_key(kv[0]))]
        text += "\n\n" + markdown_table(["method", "controller", "model version"], rows)
    return text


def capped(m: str) -> pl.Expr:
    """A step metric as `pipelines.metrics` counts it: TTC and time headway capped, jerk as |jerk|."""
    if m == "ttc":
        return pl.col("ttc").clip(upper_bound=metrics.TTC_CAP_S)
    if m == "time_headway":
        return pl.col("time_headway").clip(upper_bound=metrics.HEADWAY_CAP_S)
    return pl.col(m).abs()


def values(df: pl.DataFrame, metric: str) -> np.ndarray:
    return df.select(capped(metric).cast(pl.Float64).fill_nan(None)).to_series().drop_nulls().to_numpy()


ECDF_LABELS = {"ttc": f"TTC [s] (above {metrics.TTC_CAP_S:g} s counted as {metrics.TTC_CAP_S:g})",
                "time_headway": f"time headway [s] (capped at {metrics.HEADWAY_CAP_S:g} s)"}


def step_samples(steps: pl.DataFrame, group: str, names: Sequence, b: Builder, what: str) -> dict:
    out = {}
    for n in names:
        part = steps.filter(pl.col(group) == n)
        out[n] = {m: values(part, m) for m in SAFETY}
        for m in SAFETY:
            if out[n][m].size == 0:
                b.gap(f"{what} `{n}` has no {m.replace('_', ' ')} values "
                      f"({'no controlled vehicle ever closed on a leader' if m == 'ttc' else 'no step defines it'})")
    return out


def one_seed_note(table: pl.DataFrame, b: Builder, what: str) -> None:
    thin = table.filter((pl.col("seeds") == 1))
    if thin.height:
        b.gap(f"{', '.join(str(x) for x in thin[table.columns[0]].to_list())}: one seed only, so no 95 % "
              f"interval (bounds left empty) for {what}")




DRIVING_HEADER = ["reached line", "zone travel time [s]", "out of support", "cut by the safety law"]


def driving_cells(r: dict) -> list[str]:
    """Whether the policy drives, and on its own: reached share, zone travel time, out-of-support
    share, the share of decisions the safety law cut (`metrics.shield_share`)."""
    return [fmt_ci(r, "reached_line_share", 3, True), fmt_ci(r, "travel_time_mean", 1), fmt_ci(r, "ood_share", 3, True),
            fmt_ci(r, "shield_share", 3, True)]


def signed_pct(x) -> str:
    return "–" if x is None else f"{100 * x:+.1f} %"


def num(x) -> float | None:
    try:
        return None if x is None else float(x)
    except (TypeError, ValueError):
        return None


