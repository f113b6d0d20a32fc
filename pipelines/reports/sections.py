"""One report section per experiment (E1–E6) and one for training.

Each `report_*` reads what the experiment wrote (`write_evaluation`'s parquet files and
`run.json`), writes its figures as PNG files into `out_dir` (e.g. `reports/e1_methods/`), and
returns a `Section` whose links are relative to `report_dir`, by default the folder above
`out_dir` (`reports/`, where `write_report` writes `report.md`). Missing or thin inputs (no TTC for a
method, one seed, one volume) never stop a section: what could not be shown is listed in the
section's "Gaps".
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import polars as pl

from pipelines import metrics
from pipelines.reports import plots
from pipelines.reports.document import Builder, Experiment, Section
from pipelines.reports.paper import PAPER_DECISION_TIME_MS, PAPER_TABLE5, PAPER_TEXT_CRR, PAPER_TEXT_RULE_BASED
from pipelines.reports.tables import (DRIVING_METRICS, ci_over_seeds, fmt, fmt_ci, markdown_table, method_table,
                                      order_key, robustness_table, seed_table, t_quantile_975)
from pipelines.scenario import VOLUME_LEVELS

#: Time–distance diagrams: how many vehicles of one lane, entering one after another, are drawn.
TRAJECTORY_VEHICLES = 12
#: E3's variants in the paper's order (Fig. 10) and how the figures name them.
ABLATION_LABELS = {"full": "Full", "relvel_minus": "RelVel−", "spat_minus": "SPaT−",
                   "jerk_minus": "Jerk−", "slowpen_minus": "SlowPen−"}
#: The step metrics the distributions show (ECDFs, box plots).
_SAFETY = ["ttc", "jerk", "time_headway"]


# --- shared pieces ---------------------------------------------------------------------

def _run_summary(exp: Experiment) -> str:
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


def _capped(m: str) -> pl.Expr:
    """A step metric as `pipelines.metrics` counts it: TTC and time headway capped, jerk as |jerk|."""
    if m == "ttc":
        return pl.col("ttc").clip(upper_bound=metrics.TTC_CAP_S)
    if m == "time_headway":
        return pl.col("time_headway").clip(upper_bound=metrics.HEADWAY_CAP_S)
    return pl.col(m).abs()


def _values(df: pl.DataFrame, metric: str) -> np.ndarray:
    return df.select(_capped(metric).cast(pl.Float64).fill_nan(None)).to_series().drop_nulls().to_numpy()


_ECDF_LABELS = {"ttc": f"TTC [s] (above {metrics.TTC_CAP_S:g} s counted as {metrics.TTC_CAP_S:g})",
                "time_headway": f"time headway [s] (capped at {metrics.HEADWAY_CAP_S:g} s)"}


def _step_samples(steps: pl.DataFrame, group: str, names: Sequence, b: Builder, what: str) -> dict:
    out = {}
    for n in names:
        part = steps.filter(pl.col(group) == n)
        out[n] = {m: _values(part, m) for m in _SAFETY}
        for m in _SAFETY:
            if out[n][m].size == 0:
                b.gap(f"{what} `{n}` has no {m.replace('_', ' ')} values "
                      f"({'no controlled vehicle ever closed on a leader' if m == 'ttc' else 'no step defines it'})")
    return out


def _one_seed_note(table: pl.DataFrame, b: Builder, what: str) -> None:
    thin = table.filter((pl.col("seeds") == 1))
    if thin.height:
        b.gap(f"{', '.join(str(x) for x in thin[table.columns[0]].to_list())}: one seed only, so no 95 % "
              f"interval (bounds left empty) for {what}")


# --- E1 -----------------------------------------------------------------------------------

def report_e1(exp_dir: Path, out_dir: Path, report_dir: Path | None = None) -> Section:
    """E1, the method comparison (paper §5.2): ECDFs (Fig. 6), time–distance diagrams (Fig. 7), Table 4."""
    exp = Experiment.open(exp_dir)
    b = Builder(exp.name, "E1 — method comparison (Fig. 6, Fig. 7, Table 4)", out_dir, report_dir, exp.gaps)
    b.text(_run_summary(exp))
    b.text("Every controlled vehicle (CAV) in the control zone at every 0.5 s step; the metrics are "
           "those of `pipelines/metrics.py`.")
    steps = exp.read("steps", ["method", "seed", "veh_id", "t_s", "lane", "d", "phase", *_SAFETY],
                     where=pl.col("is_cav"))
    if steps is not None and steps.height:
        names = plots.ordered(steps["method"].unique().to_list())
        samples = _step_samples(steps, "method", names, b, "method")
        b.figure("ecdf", plots.ecdf_figure(samples, _SAFETY, "ECDFs of TTC, jerk and time headway (CAVs)",
                                           _ECDF_LABELS),
                 "Fig. 6 — empirical cumulative distributions of TTC, |jerk| and time headway per method, "
                 "all CAV steps of all seeds.", "ECDFs of TTC, jerk and time headway")
        traj, sig, seed = _sample_trajectories(steps, names)
        zone = (exp.run.get("control_zone") or {}).get("start_m")
        b.figure("trajectories", plots.time_distance_figure(traj, sig, f"Sampled trajectories (seed {seed})",
                                                            zone_start_m=zone),
                 f"Fig. 7 — time–distance diagrams: up to {TRAJECTORY_VEHICLES} CAVs of one lane entering one "
                 "after another (the same vehicles in every panel: the seed fixes the demand); each point is a "
                 "0.5 s step coloured by the signal state, so its spacing shows speed; the band at the stop "
                 "line is the signal, the dashed line the start of the control zone.", "time–distance diagrams")
    elif steps is not None:
        b.gap("steps.parquet holds no CAV step: no ECDF and no trajectories")
    episodes = exp.read("episodes")
    if episodes is not None:
        table = method_table(episodes)
        b.table("method_table", table, _table4_markdown(table))
        if not table.filter(pl.col("seeds") > 0).height:
            b.gap("episodes.parquet holds no CAV episode: Table 4 shows the paper's values only")
        _one_seed_note(table.filter(pl.col("seeds") > 0), b, "Table 4")
        if steps is None:  # otherwise the step distributions have said it already
            for m in table.filter((pl.col("seeds") > 0) & pl.col("ttc_mean").is_null())["method"].to_list():
                b.gap(f"method `{m}` has no ttc values in any episode: its TTC columns are empty")
    b.text(_table4_notes())
    return b.section()


def _sample_trajectories(steps: pl.DataFrame, names: list[str]) -> tuple[dict, dict, int]:
    """The same vehicles in every method's panel: the busiest lane's CAVs entering one after another."""
    seeds = [set(steps.filter(pl.col("method") == n)["seed"].unique().to_list()) for n in names]
    common = set.intersection(*seeds) if seeds else set()
    seed = min(common) if common else int(steps["seed"].min())
    ep = steps.filter(pl.col("seed") == seed)
    ref = ep.filter(pl.col("method") == next((n for n in names if n in ep["method"].unique().to_list()), names[0]))
    first = ref.sort("t_s").group_by("veh_id").agg(pl.col("t_s").first().alias("t0"), pl.col("lane").first())
    start = ref["t_s"].min() if ref.height else 0.0
    entering = first.filter(pl.col("t0") > start) if first.filter(pl.col("t0") > start).height else first
    ids: list[str] = []
    if entering.height:
        lane = entering["lane"].mode().sort()[0]
        ids = entering.filter(pl.col("lane") == lane).sort("t0").head(TRAJECTORY_VEHICLES)["veh_id"].to_list()
    traj, sig = {}, {}
    for n in names:
        mine = ep.filter(pl.col("method") == n)
        traj[n] = mine.filter(pl.col("veh_id").is_in(ids)).select("veh_id", "t_s", "d", "phase")
        lo, hi = (traj[n]["t_s"].min(), traj[n]["t_s"].max()) if traj[n].height else (0.0, -1.0)
        sig[n] = mine.filter(pl.col("t_s").is_between(lo, hi)).select("t_s", "phase")
    return traj, sig, seed


_T4_COLUMNS = [("reached_line_share", "reached line", True), ("travel_time_mean", "zone travel time [s]", True),
               ("stopped_share", "stopped > 1 cycle", False), ("ood_share", "out of support", True),
               ("ttc_mean", "TTC mean [s]", True), ("ttc_std", "TTC std", False), ("ttc_cv", "TTC CV", False),
               ("jerk_mean", "jerk mean [m/s³]", True), ("jerk_std", "jerk std", False), ("jerk_cv", "jerk CV", False),
               ("time_headway_mean", "TH mean [s]", True), ("time_headway_std", "TH std", False),
               ("time_headway_cv", "TH CV", False), ("near_miss_2s", "near-miss TTC<2 s", True),
               ("near_miss_05s", "near-miss TTC<0.5 s", True), ("collisions", "collisions / episode", True)]
#: Shares shown as percentages.
_PERCENT = ("near_miss", "reached_line_share", "stopped_share", "ood_share", "_cap_share", "censored_share")


def _t4_format(m: str) -> tuple[int, bool]:
    """(digits, as percent) as the paper prints the column: CVs with 2 decimals, rates in %."""
    return (2, False) if m.endswith("_cv") else (3, any(p in m for p in _PERCENT))


def _table4_markdown(table: pl.DataFrame) -> str:
    header = ["method", "source", "seeds", *[h for _, h, _ in _T4_COLUMNS]]
    rows = []
    for r in table.iter_rows(named=True):
        if r["seeds"]:
            rows.append([f"**{r['method']}**", "ours", r["seeds"],
                         *[fmt_ci(r, m, *_t4_format(m)) if ci else fmt(r[m], *_t4_format(m)) for m, _, ci in _T4_COLUMNS]])
        if r.get("paper_ttc_mean") is not None:
            rows.append([r["method"], "paper", "–", *[fmt(r.get(f"paper_{m}"), *_t4_format(m)) for m, _, _ in _T4_COLUMNS]])
    return ("**Table 4 — ours (mean over seeds [95 % t-interval]) beside the paper's values.** "
            "The first four columns say whether a method drives at all — read them first: a vehicle that "
            "stalls has no conflicts, so its safety columns look excellent. Intervals are shown for the means, "
            "rates, collisions and travel time; the CSV holds them for every column, with the near-miss rates "
            "over all steps and the shares the TTC cap touched.\n\n" + markdown_table(header, rows))


def _table4_notes() -> str:
    return (
        "How to read Table 4: each seed's value is the mean over that seed's episodes of the per-episode "
        "metric (E1 runs one episode per seed); the table shows the mean over seeds and mean ± t(0.975, n−1)·s/√n "
        "over the n seeds (bounds empty with one seed; lower bounds clipped at 0). Standard deviations and "
        "CVs are within an episode, then averaged over seeds. Every metric is taken in the control zone. "
        "*Reached line*: of the CAVs that entered the zone after the warm-up early enough to cross it at free "
        "speed and wait out one signal cycle, the share that reached the stop line; *zone travel time*: the "
        "time in the zone of every CAV that entered it after the warm-up, a CAV still there at the end "
        "counting with its time so far; *stopped > 1 cycle*: the share that stood still longer than one "
        "cycle; *out of support*: the share of decisions with a feature outside the policy's training range "
        "(clipped into it; 0 for methods that were not learned). Near-miss rates are shares of the steps "
        f"where TTC is defined (closing on a leader), as the paper's Table 4 must be read; TTC above "
        f"{metrics.TTC_CAP_S:g} s counts as {metrics.TTC_CAP_S:g} s (`ttc_cap_share` in the CSV). The paper's values (its Table 4) come from its own network, "
        "demand and the real CitySim data, so they are a reference point, not a target. The paper's text "
        f"quotes other CRR figures than its table (mean TTC {PAPER_TEXT_CRR['ttc_mean']} s against "
        f"{PAPER_TEXT_RULE_BASED['ttc_mean']} s for the rule-based method, jerk {PAPER_TEXT_CRR['jerk_mean']} "
        f"against {PAPER_TEXT_RULE_BASED['jerk_mean']} m/s³, headway {PAPER_TEXT_CRR['time_headway_mean']} s); "
        "we show the table's.")


# --- E2 -----------------------------------------------------------------------------------

def _volume_key(v) -> tuple:
    names = list(VOLUME_LEVELS)
    if v in names:
        return (0, names.index(v), "")
    try:
        return (1, float(v), "")
    except (TypeError, ValueError):
        return (2, 0.0, str(v))


def report_e2(exp_dir: Path, out_dir: Path, report_dir: Path | None = None) -> Section:
    """E2, mixed traffic (paper §5.3): TTC, jerk and headway over MPR per volume (Fig. 8), CAV vs HDV (Fig. 9)."""
    exp = Experiment.open(exp_dir)
    b = Builder(exp.name, "E2 — mixed traffic: MPR × volume, CAV vs HDV (Figs. 8–9)", out_dir, report_dir, exp.gaps)
    b.text(_run_summary(exp))
    steps = exp.read("steps", [*metrics.KEYS, "veh_id", "is_cav", "t_s", "d", "v", "a", "controlled", "ood", *_SAFETY])
    if steps is None or steps.height == 0:
        if steps is not None:
            b.gap("steps.parquet is empty: no curves")
        return b.section()
    collisions = exp.read("collisions")
    collisions = collisions if collisions is not None else pl.DataFrame()
    episodes_meta, vehicles = exp.read("decisions"), exp.read("vehicles")
    if episodes_meta is None or vehicles is None:  # (the read has named the missing file as a gap)
        return b.section()
    shown = ["ttc_mean", "jerk_mean", "time_headway_mean"]
    kept = [*shown, "near_miss_2s", "throughput_veh_per_h", "collisions", "reached_line_share", "travel_time_mean"]
    mprs = sorted(steps["mpr"].unique().to_list())
    volumes = sorted(steps["volume"].unique().to_list(), key=_volume_key)
    if len(mprs) == 1:
        b.gap(f"one MPR level only ({mprs[0]:g}): the curves are single points")
    if len(volumes) == 1:
        b.gap(f"one volume only ({volumes[0]}): Fig. 8 has a single curve")

    all_veh = metrics.summarize(steps, vehicles, collisions, episodes_meta, ["mpr", "volume", "seed"])
    rank = {v: i for i, v in enumerate(volumes)}
    fig8 = ci_over_seeds(all_veh, ["mpr", "volume"], kept).sort(
        pl.col("volume").replace_strict(rank, return_dtype=pl.Int64), "mpr")
    b.figure("mpr_volume", plots.line_panels(fig8, "mpr", "volume", shown,
                                             "TTC, jerk and time headway over MPR, per volume (all vehicles)",
                                             "CAV market penetration rate", lambda v: f"volume {v}",
                                             series_order=volumes, palette=plots.sequential(volumes)),
             "Fig. 8 — mean TTC, |jerk| and time headway of all vehicles on the study approach against the CAV "
             "market penetration rate, one line per traffic volume (veh/h/lane levels: "
             + ", ".join(f"{k} {v:g}" for k, v in VOLUME_LEVELS.items()) + ").", "metrics over MPR per volume")
    split = metrics.summarize(steps, vehicles, collisions, episodes_meta, ["mpr", "is_cav", "seed"])
    fig9 = ci_over_seeds(split, ["mpr", "is_cav"], kept).sort("is_cav", "mpr")
    b.figure("cav_hdv", plots.line_panels(fig9, "mpr", "is_cav", shown, "CAVs and HDVs over MPR",
                                          "CAV market penetration rate", lambda c: "CAV" if c else "HDV",
                                          series_order=[True, False], palette=plots.VEHICLE_COLOURS),
             "Fig. 9 — the same metrics for CAVs and HDVs separately" +
             (f" (volumes {', '.join(map(str, volumes))} pooled)" if len(volumes) > 1 else "") +
             "; at MPR 0 there is no CAV, and at MPR 1 the HDVs are the turning vehicles of the approach.", "CAV vs HDV over MPR")
    if not fig9.filter(pl.col("is_cav")).height:
        b.gap("no CAV in any episode: Fig. 9 shows HDVs only")
    header = ["MPR", "volume", "seeds", "reached line", "zone travel time [s]", "TTC mean [s]", "jerk mean [m/s³]",
              "TH mean [s]", "near-miss TTC<2 s", "throughput [veh/h]"]
    rows = [[f"{r['mpr']:g}", r["volume"], r["seeds"], fmt_ci(r, "reached_line_share", 3, True),
             fmt_ci(r, "travel_time_mean", 1), fmt_ci(r, "ttc_mean"), fmt_ci(r, "jerk_mean"),
             fmt_ci(r, "time_headway_mean"), fmt_ci(r, "near_miss_2s", 3, True), fmt_ci(r, "throughput_veh_per_h", 0)]
            for r in fig8.iter_rows(named=True)]
    b.table("mpr_volume", fig8, "**All vehicles per MPR and volume** (mean over seeds [95 % t-interval]).\n\n"
            + markdown_table(header, rows))
    b.table("cav_hdv", fig9)
    _one_seed_note(fig8.with_columns(pl.format("MPR {} / {}", "mpr", "volume").alias("mpr")), b, "E2")
    return b.section()


# --- E3 -----------------------------------------------------------------------------------

def _variants_info(exp: Experiment) -> dict[str, dict]:
    return exp.run.get("variants") or {}


def report_e3(exp_dir: Path, out_dir: Path, report_dir: Path | None = None) -> Section:
    """E3, ablations (paper §5.4.1): box plots of TTC, jerk and headway per retrained variant (Fig. 10)."""
    exp = Experiment.open(exp_dir)
    b = Builder(exp.name, "E3 — ablations (Fig. 10)", out_dir, report_dir, exp.gaps)
    b.text(_run_summary(exp))
    info = _variants_info(exp)
    steps = exp.read("steps", ["method", "variant", *_SAFETY], where=pl.col("is_cav"))
    present = steps["variant"].unique().to_list() if steps is not None else []
    order = [v for v in ABLATION_LABELS if v in present] + sorted(v for v in present if v not in ABLATION_LABELS)
    if steps is not None and steps.height:
        if steps["method"].n_unique() > 1:
            b.gap(f"several methods in one ablation run ({', '.join(sorted(steps['method'].unique()))}): pooled per variant")
        samples = _step_samples(steps, "variant", order, b, "variant")
        b.figure("ablation_boxes", plots.box_panels(samples, _SAFETY, "Ablations: TTC, jerk and time headway (CAVs)",
                                                    ABLATION_LABELS),
                 "Fig. 10 — box plots per ablation (all CAV steps of all seeds; boxes: quartiles and median, "
                 "whiskers 1.5 × IQR, outliers not drawn). RelVel−: no leader speed/acceleration features; "
                 "SPaT−: no signal features; Jerk−: no jerk penalty; SlowPen−: no low-speed penalty.", "ablation box plots")
        quant = steps.group_by("variant").agg(
            *[e for m in _SAFETY for e in (
                _capped(m).median().alias(f"{m}_median"), _capped(m).quantile(0.25).alias(f"{m}_q25"),
                _capped(m).quantile(0.75).alias(f"{m}_q75"))])
    else:
        quant = None
        if steps is not None:
            b.gap("steps.parquet holds no CAV step: no box plots")
    if "full" not in present and present:
        b.gap("no `full` variant: the ablations have nothing to be compared with")
    episodes = exp.read("episodes")
    if episodes is not None:
        table = seed_table(episodes, ["variant"], [*DRIVING_METRICS, "ttc_mean", "jerk_mean", "time_headway_mean",
                                                   "near_miss_2s", "collisions"])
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
            rows.append([ABLATION_LABELS.get(r["variant"], r["variant"]), f"`{r['model_version'] or '–'}`", r["seeds"],
                         *_driving_cells(r), *[f"{fmt_ci(r, f'{m}_mean')}; median {_median_iqr(r, m)}" for m in _SAFETY]])
        b.table("ablations", table, "**Per variant**: mean over seeds [95 % t-interval]; median (interquartile "
                "range) over all CAV steps.\n\n" + markdown_table(
                    ["variant", "model version", "seeds", *_DRIVING_HEADER, "TTC [s]", "jerk [m/s³]", "TH [s]"], rows))
        _one_seed_note(table, b, "E3")
    return b.section()


def _median_iqr(r: dict, m: str) -> str:
    if r.get(f"{m}_median") is None:
        return "–"
    return f"{fmt(r[f'{m}_median'], 2)} ({fmt(r[f'{m}_q25'], 2)}–{fmt(r[f'{m}_q75'], 2)})"


# --- E4 -----------------------------------------------------------------------------------

def report_e4(exp_dir: Path, out_dir: Path, report_dir: Path | None = None) -> Section:
    """E4, reward weights (paper §5.4.1): heat maps of TTC and jerk over weight1 × weight2 (Fig. 11)."""
    exp = Experiment.open(exp_dir)
    b = Builder(exp.name, "E4 — reward weights (Fig. 11)", out_dir, report_dir, exp.gaps)
    b.text(_run_summary(exp))
    b.text("weight1 weighs the TTC and jerk terms (RewardConfig w3 and w2), weight2 the distance travelled (w1) "
           "(paper §5.4.1); "
           "each cell is one policy retrained with those weights.")
    info = _variants_info(exp)
    if not info:
        b.gap("run.json lists no `variants` with their weights: no heat map can be placed")
    episodes = exp.read("episodes")
    if episodes is None:
        return b.section()
    table = seed_table(episodes, ["variant"], [*DRIVING_METRICS, "ttc_mean", "jerk_mean", "time_headway_mean",
                                               "near_miss_2s", "collisions"])
    # The paper's weight1 (TTC and jerk) and weight2 (distance) place a cell; w1–w3 are the
    # RewardConfig weights they map to (pipelines.rewards.paper_weights), shown in the table.
    weights = pl.DataFrame([{"variant": k, "weight1": _num(v.get("weight1")), "weight2": _num(v.get("weight2")),
                             "w1": _num(v.get("w1")), "w2": _num(v.get("w2")), "w3": _num(v.get("w3")),
                             "model_version": v.get("model_version")} for k, v in info.items()],
                           schema={"variant": pl.String, "weight1": pl.Float64, "weight2": pl.Float64,
                                   "w1": pl.Float64, "w2": pl.Float64, "w3": pl.Float64, "model_version": pl.String})
    table = table.join(weights, on="variant", how="left").sort("weight1", "weight2", nulls_last=True)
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
        missing = int(np.isnan(grid["ttc_mean"]).sum())
        if missing:
            b.gap(f"{missing} of {grid['ttc_mean'].size} (weight1, weight2) cells have no result (grey, 'n/a')")
        if len(w1s) * len(w2s) == 1:
            b.gap("one weight pair only: no sensitivity can be read")
        b.figure("reward_weights", plots.heatmaps(
            [("mean TTC [s]", w1s, w2s, grid["ttc_mean"], "viridis"),
             ("mean |jerk| [m/s³]", w1s, w2s, grid["jerk_mean"], "viridis_r")],
            "weight2 (distance travelled)", "weight1 (TTC and jerk)", "Reward weights: CAV TTC and jerk"),
            "Fig. 11 — mean TTC (left) and mean |jerk| (right) of the CAVs per reward-weight pair, means over "
            "seeds; brighter is better in both.", "reward-weight heat maps")
    rows = [[r["variant"], fmt(r["weight1"], 2), fmt(r["weight2"], 2), fmt(r["w1"], 2), fmt(r["w2"], 2), fmt(r["w3"], 2),
             f"`{r['model_version'] or '–'}`",
             r["seeds"], *_driving_cells(r), fmt_ci(r, "ttc_mean"), fmt_ci(r, "jerk_mean"), fmt_ci(r, "time_headway_mean")]
            for r in table.iter_rows(named=True)]
    b.table("reward_weights", table, "**Per weight variant** (mean over seeds [95 % t-interval]).\n\n" + markdown_table(
        ["variant", "weight1", "weight2", "w1 (distance)", "w2 (jerk)", "w3 (TTC)", "model version", "seeds",
         *_DRIVING_HEADER, "TTC mean [s]", "jerk mean [m/s³]", "TH mean [s]"], rows))
    _one_seed_note(table, b, "E4")
    return b.section()


def _num(x) -> float | None:
    try:
        return None if x is None else float(x)
    except (TypeError, ValueError):
        return None


# --- E5 -----------------------------------------------------------------------------------

_T5 = ["ttc_mean", "jerk_mean", "time_headway_mean"]


def report_e5(exp_dir: Path, out_dir: Path, report_dir: Path | None = None) -> Section:
    """E5, robustness at inference (paper §5.4.2): the champion under faults against no fault (Table 5)."""
    exp = Experiment.open(exp_dir)
    b = Builder(exp.name, "E5 — robustness to communication and sensor faults (Table 5)", out_dir, report_dir, exp.gaps)
    b.text(_run_summary(exp))
    faults = exp.run.get("faults") or {}
    if faults:
        b.text("Faults: " + "; ".join(
            f"`{k}` = " + (", ".join(f"{fk} {fv}" for fk, fv in v.items() if fv not in (False, 0, 0.0, None)) or "none")
            for k, v in faults.items()) + ".")
    episodes = exp.read("episodes")
    if episodes is None:
        return b.section()
    table = robustness_table(episodes)
    has_baseline = table.filter(pl.col("fault") == "none").height > 0
    if not has_baseline:
        b.gap("no fault-free (`none`) episodes: no relative change can be computed, so no figure")
    degraded = table.filter(pl.col("fault") != "none")
    if degraded.height and has_baseline:
        several = table["method"].n_unique() > 1
        labels = [f"{r['method']}: {r['fault']}" if several else r["fault"] for r in degraded.iter_rows(named=True)]
        ours = {(lab, m): (r[f"{m}_change"], r[f"{m}_change_lo"], r[f"{m}_change_hi"])
                for lab, r in zip(labels, degraded.iter_rows(named=True)) for m in _T5}
        paper = {(lab, m): r.get(f"paper_{m}_change") for lab, r in zip(labels, degraded.iter_rows(named=True)) for m in _T5}
        b.figure("robustness", plots.change_bars(labels, _T5, ours, paper,
                                                 "Change of the CAV metrics under faults against no fault"),
                 "Relative change of mean TTC, |jerk| and time headway under each fault, against the same policy "
                 "without fault on the same seeds (mean of the per-seed changes, 95 % t-interval); diamonds: the "
                 "paper's Table 5 (V2I loss = 'CRR without SPaT', V2V loss = 'CRR without V2V').", "change under faults")
    elif not degraded.height:
        b.gap("no episode with a fault: nothing to compare")
    rows = []
    for r in table.iter_rows(named=True):
        rows.append([r["method"], r["fault"], "ours", r["seeds"], *_driving_cells(r),
                     *[f"{fmt_ci(r, m)} ({_signed_pct(r.get(f'{m}_change'))})" for m in _T5],
                     fmt_ci(r, "near_miss_2s", 3, True), fmt_ci(r, "collisions", 2)])
        if r.get("paper_ttc_mean") is not None:
            rows.append([r["method"], r["fault"], f"paper: {r['paper_scenario']}", "–", *["–"] * len(_DRIVING_HEADER),
                         *[f"{fmt(r[f'paper_{m}'])} ({_signed_pct(r[f'paper_{m}_change'])})" for m in _T5], "–", "–"])
    b.table("robustness_table", table, "**Table 5 — ours (mean over seeds [95 % t-interval], change against no fault) beside "
            "the paper's.**\n\n" + markdown_table(
                ["method", "fault", "source", "seeds", *_DRIVING_HEADER, "mean TTC [s]", "mean jerk [m/s³]", "mean TH [s]",
                 "near-miss TTC<2 s", "collisions / episode"], rows))
    _one_seed_note(table.with_columns(pl.format("{} / {}", "method", "fault").alias("method")), b, "E5")
    missing = [f for f in PAPER_TABLE5 if f not in table["fault"].to_list()]
    if missing:
        b.gap(f"the paper's scenarios not run here: {', '.join(missing)}")
    return b.section()


_DRIVING_HEADER = ["reached line", "zone travel time [s]", "out of support"]


def _driving_cells(r: dict) -> list[str]:
    """Whether the policy drives: reached share, zone travel time, out-of-support share."""
    return [fmt_ci(r, "reached_line_share", 3, True), fmt_ci(r, "travel_time_mean", 1), fmt_ci(r, "ood_share", 3, True)]


def _signed_pct(x) -> str:
    return "–" if x is None else f"{100 * x:+.1f} %"


# --- E6 -----------------------------------------------------------------------------------

def report_e6(exp_dir: Path, out_dir: Path, report_dir: Path | None = None) -> Section:
    """E6, decision time (paper §5.2.1): time per decision of CRR vs MPC over sampled decisions."""
    exp = Experiment.open(exp_dir)
    b = Builder(exp.name, "E6 — decision time", out_dir, report_dir, exp.gaps)
    b.text(_run_summary(exp))
    dt = exp.read("decision_times", ["method", "decision", "time_ms"])
    if dt is None or dt.height == 0:
        if dt is not None:
            b.gap("decision_times.parquet is empty")
        return b.section()
    names = plots.ordered(dt["method"].unique().to_list())
    samples = {n: dt.filter(pl.col("method") == n)["time_ms"].cast(pl.Float64).drop_nulls().to_numpy() for n in names}
    b.figure("decision_time", plots.decision_time_figure(samples, PAPER_DECISION_TIME_MS, "Time per decision"),
             "Cumulative distribution of the time per decision (log scale); dashed: the paper's mean "
             f"(CRR {PAPER_DECISION_TIME_MS['crr']:g} ms, MPC {PAPER_DECISION_TIME_MS['mpc']:g} ms).", "decision time ECDF")
    rows_df = []
    for n in names:
        v = samples[n]
        mean = float(v.mean()) if v.size else None
        half = (t_quantile_975(v.size - 1) * float(v.std(ddof=1)) / np.sqrt(v.size)) if v.size >= 2 else None
        rows_df.append({"method": n, "decisions": int(v.size), "time_ms_mean": mean,
                        "time_ms_mean_lo": None if half is None else mean - half,
                        "time_ms_mean_hi": None if half is None else mean + half,
                        "time_ms_median": float(np.median(v)) if v.size else None,
                        "time_ms_p95": float(np.quantile(v, 0.95)) if v.size else None,
                        "time_ms_max": float(v.max()) if v.size else None,
                        "paper_time_ms_mean": PAPER_DECISION_TIME_MS.get(n)})
    table = pl.DataFrame(rows_df, schema_overrides={k: pl.Float64 for k in rows_df[0] if k not in ("method", "decisions")})
    crr = table.filter(pl.col("method") == "crr")["time_ms_mean"]
    table = table.with_columns((pl.col("time_ms_mean") / (crr[0] if crr.len() and crr[0] else None)).alias("ratio_to_crr"))
    if "crr" not in names:
        b.gap("no `crr` decisions: no ratio to CRR")
    rows = [[r["method"], f"{r['decisions']:,}", fmt_ci(r, "time_ms_mean", 3), fmt(r["time_ms_median"], 3),
             fmt(r["time_ms_p95"], 3), fmt(r["time_ms_max"], 3), fmt(r["ratio_to_crr"], 2),
             fmt(r["paper_time_ms_mean"], 1)] for r in table.iter_rows(named=True)]
    paper = PAPER_DECISION_TIME_MS
    b.table("decision_time", table, f"**Time per decision [ms]** (the interval is over decisions; the paper: CRR "
            f"{paper['crr'] / 1e3:g} s, MPC {paper['mpc'] / 1e3:g} s, about {paper['mpc'] / paper['crr']:.0f} times "
            "longer).\n\n" + markdown_table(
                ["method", "decisions", "mean [95 % CI]", "median", "95th pct", "max", "× CRR", "paper mean"], rows))
    return b.section()


# --- training -----------------------------------------------------------------------------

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
