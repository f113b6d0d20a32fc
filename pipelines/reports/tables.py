"""The report's tables: metrics per method (or variant, fault …) as means over seeds with 95 %
t-intervals, the paper's values beside them, and Markdown rendering.

How an interval is made: each seed's value is the mean of that seed's episodes (one episode
per seed and scenario in our experiments); the table gives the mean of the seeds' values and
mean ± t(0.975, n − 1) · s / √n over the n seeds that have a value. With one seed there is no
spread to estimate: the bounds are null and the report says so.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import polars as pl

from pipelines.methods import METHODS
from pipelines.metrics import SHARES
from pipelines.reports.paper import PAPER_TABLE4, PAPER_TABLE5
from pipelines.stats import t_quantile_975

#: Whether a method drives at all, and on its own (`pipelines.metrics`): read before any safety
#: number, since a stalled vehicle has no conflicts and one the safety law brakes for has the law's.
DRIVING_METRICS = ["reached_line_share", "travel_time_mean", "stopped_share", "stops_mean", "ood_share", "shield_share"]
#: Table 4's columns, as `pipelines.metrics` names them, plus collisions, the driving metrics, the
#: near-miss rates over all steps, the share of TTC values the cap touched and the vehicle-steps
#: braking at the bound (`emergency_braking`, per episode, and `emergency_braking_share` of the vehicle-steps).
TABLE4_METRICS = [*DRIVING_METRICS, "ttc_mean", "ttc_std", "ttc_cv", "jerk_mean", "jerk_std", "jerk_cv",
                  "time_headway_mean", "time_headway_std", "time_headway_cv",
                  "near_miss_2s", "near_miss_05s", "collisions", "near_miss_2s_all_steps", "near_miss_05s_all_steps",
                  "ttc_cap_share", "travel_time_censored_share", "emergency_braking", "emergency_braking_share"]
#: Table 5's columns, plus the near-miss rates, collisions, braking at the bound and the driving metrics.
TABLE5_METRICS = ["ttc_mean", "jerk_mean", "time_headway_mean", "near_miss_2s", "near_miss_05s", "collisions",
                  "emergency_braking", "emergency_braking_share", *DRIVING_METRICS]
#: The paper's method order (Table 4 is alphabetical; CRR first reads better), then ours.
METHOD_ORDER = list(METHODS)

def order_key(name: str) -> tuple[int, str]:
    return (METHOD_ORDER.index(name), "") if name in METHOD_ORDER else (len(METHOD_ORDER), str(name))


def per_seed(episodes: pl.DataFrame, by: Sequence[str], metrics: Sequence[str], cav_only: bool = True) -> pl.DataFrame:
    """One row per group and seed: the mean of the seed's episodes for each metric (NaN as null)."""
    df = episodes
    if cav_only and "is_cav" in df.columns:
        df = df.filter(pl.col("is_cav"))
    present = [m for m in metrics if m in df.columns]
    return (df.with_columns(pl.col(m).cast(pl.Float64).fill_nan(None) for m in present)
            .group_by([*by, "seed"]).agg(pl.col(m).mean() for m in present)
            .with_columns(pl.lit(None, dtype=pl.Float64).alias(m) for m in metrics if m not in present))


def ci_over_seeds(seeds: pl.DataFrame, by: Sequence[str], metrics: Sequence[str],
                  non_negative: bool = True) -> pl.DataFrame:
    """Per group: `seeds` (how many), and for each metric its mean over seeds, `_lo` and `_hi`.

    `non_negative`: the metrics cannot be below 0 (all of Table 4's), so a lower bound is
    clipped there, and a share's upper bound at 1 (`metrics.SHARES`); a relative change can be
    anything, so `robustness_table` passes False.
    """
    if seeds.height == 0:
        return pl.DataFrame(schema={**{b: seeds.schema[b] for b in by}, "seeds": pl.UInt32,
                                    **{f"{m}{s}": pl.Float64 for m in metrics for s in ("", "_lo", "_hi")}})
    agg = seeds.group_by(list(by)).agg(
        pl.col("seed").n_unique().alias("seeds"),
        *[e for m in metrics for e in (pl.col(m).mean().alias(m), pl.col(m).std().alias(f"_{m}_sd"),
                                       pl.col(m).count().alias(f"_{m}_n"))])
    n_max = max(2, max(int(agg[f"_{m}_n"].max() or 0) for m in metrics))
    tq = {n: t_quantile_975(n - 1) for n in range(2, n_max + 1)}
    out = []
    for m in metrics:
        n, sd = pl.col(f"_{m}_n"), pl.col(f"_{m}_sd")
        half = pl.when(n >= 2).then(n.replace_strict(tq, default=None, return_dtype=pl.Float64) * sd / n.sqrt())
        lo = pl.col(m) - half
        hi = pl.col(m) + half
        if non_negative:
            lo, hi = lo.clip(lower_bound=0.0), hi.clip(upper_bound=1.0) if m in SHARES else hi
        out += [lo.alias(f"{m}_lo"), hi.alias(f"{m}_hi")]
    cols = [*by, "seeds", *[f"{m}{s}" for m in metrics for s in ("", "_lo", "_hi")]]
    return agg.with_columns(out).select(cols)


def seed_table(episodes: pl.DataFrame, by: Sequence[str], metrics: Sequence[str] = TABLE4_METRICS,
               cav_only: bool = True) -> pl.DataFrame:
    """Metrics per group `by` as means over seeds with 95 % t-intervals (controlled vehicles by default)."""
    return ci_over_seeds(per_seed(episodes, by, metrics, cav_only), by, metrics)


def method_table(episodes: pl.DataFrame, cav_only: bool = True) -> pl.DataFrame:
    """Table 4 per method: TTC, jerk and headway mean/std/CV, near-miss rates, collisions and
    travel time per episode, as means over seeds with `_lo`/`_hi` 95 % bounds, and the paper's
    values as `paper_<metric>` (null where the paper has none, e.g. IDM, collisions).

    Methods the paper reports and we did not evaluate are kept, with `seeds` 0, so that the
    paper's whole table is there for reference.
    """
    ours = seed_table(episodes, ["method"], TABLE4_METRICS, cav_only)
    paper_cols = [m for m in TABLE4_METRICS if any(m in row for row in PAPER_TABLE4.values())]
    paper = pl.DataFrame([{"method": k, **{f"paper_{m}": row.get(m) for m in paper_cols}}
                          for k, row in PAPER_TABLE4.items()],
                         schema={"method": pl.String, **{f"paper_{m}": pl.Float64 for m in paper_cols}})
    table = ours.join(paper, on="method", how="full", coalesce=True).with_columns(pl.col("seeds").fill_null(0))
    return table.sort(pl.col("method").map_elements(lambda m: order_key(m)[0], return_dtype=pl.Int64), "method")


def robustness_table(episodes: pl.DataFrame, baseline: str = "none", cav_only: bool = True) -> pl.DataFrame:
    """Table 5 per method and fault: the metrics as means over seeds with 95 % bounds, their
    change relative to the same method without fault (`<metric>_change`, a fraction, with
    `_lo`/`_hi` from the seeds paired with the baseline's), and the paper's values
    (`paper_<metric>`, `paper_<metric>_change`) on the CRR rows.
    """
    by = ["method", "fault"]
    seeds = per_seed(episodes, by, TABLE5_METRICS, cav_only)
    table = ci_over_seeds(seeds, by, TABLE5_METRICS)
    base = seeds.filter(pl.col("fault") == baseline).select(
        "method", "seed", *[pl.col(m).alias(f"_base_{m}") for m in TABLE5_METRICS])
    rel = seeds.join(base, on=["method", "seed"], how="inner").select(
        *by, "seed", *[pl.when(pl.col(f"_base_{m}") != 0)  # no relative change from 0 (collisions, braking)
                       .then((pl.col(m) - pl.col(f"_base_{m}")) / pl.col(f"_base_{m}")).fill_nan(None)
                       .alias(f"{m}_change") for m in TABLE5_METRICS])
    change_cols = [f"{m}_change" for m in TABLE5_METRICS]
    changes = ci_over_seeds(rel, by, change_cols, non_negative=False).drop("seeds")
    table = table.join(changes, on=by, how="left")
    paper_rows = []
    for fault, row in PAPER_TABLE5.items():
        values = {f"paper_{m}": row[m] for m in ("ttc_mean", "jerk_mean", "time_headway_mean")}
        values.update({f"paper_{m}_change": (row[m] - PAPER_TABLE5["none"][m]) / PAPER_TABLE5["none"][m]
                       for m in ("ttc_mean", "jerk_mean", "time_headway_mean")})
        paper_rows.append({"method": "crr", "fault": fault, "paper_scenario": row["scenario"], **values})
    paper = pl.DataFrame(paper_rows)
    table = table.join(paper, on=by, how="left")
    return table.sort(pl.col("method").map_elements(lambda m: order_key(m)[0], return_dtype=pl.Int64), "method",
                      pl.col("fault") != baseline, "fault")


# --- Markdown ----------------------------------------------------------------------------

def fmt(x, digits: int = 3, percent: bool = False) -> str:
    """A number for a table cell; null and NaN as an en dash."""
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "–"
    if percent:
        return f"{100 * x:.{max(digits - 1, 0)}f} %"
    if isinstance(x, int) or (float(x).is_integer() and abs(x) >= 1000):
        return f"{int(x):,}"
    return f"{x:.{digits}f}"


def fmt_ci(row: dict, m: str, digits: int = 3, percent: bool = False) -> str:
    """'mean [lo, hi]', or the mean alone where the bounds are null (fewer than two seeds)."""
    mean, lo, hi = row.get(m), row.get(f"{m}_lo"), row.get(f"{m}_hi")
    if mean is None or lo is None or hi is None:
        return fmt(mean, digits, percent)
    return f"{fmt(mean, digits, percent)} [{fmt(lo, digits, percent)}, {fmt(hi, digits, percent)}]"


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "| " + " | ".join("---" for _ in header) + " |"]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)
