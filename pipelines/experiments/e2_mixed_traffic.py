"""E2, mixed traffic (paper §5.3): the champion over the profile's market penetration rates × traffic
volumes, CAVs and HDVs apart; its report: the metrics over MPR per volume (Fig. 8) and CAVs against
HDVs (Fig. 9)."""

from __future__ import annotations

from pathlib import Path

import polars as pl

from pipelines import metrics
from pipelines.evaluation.runs import scenario_grid
from pipelines.experiments.common import Experiment, Inputs, Outcome, finish, method_run, run_episodes
from pipelines.experiments.driving import marked, not_driving, not_driving_text
from pipelines.reports import parts, plots
from pipelines.reports.document import Builder, Experiment as Results, Section
from pipelines.reports.tables import ci_over_seeds, fmt_ci, markdown_table
from pipelines.simulation.scenario import VOLUME_LEVELS

NAME = "e2_mixed_traffic"

def run(inputs: Inputs) -> Outcome:
    prof, crr = inputs.profile, inputs.champion
    specs = scenario_grid({"crr": f"policy:{crr}"}, list(prof.mprs), list(prof.volumes), prof.eval_seeds,
                          inputs.scenario())
    result = run_episodes(inputs, specs, "E2")
    return finish(inputs, NAME, {"mprs": list(prof.mprs), "volumes": list(prof.volumes),
                                 "methods": {"crr": method_run(f"policy:{crr}", crr)}}, result)

def _volume_key(v) -> tuple:
    names = list(VOLUME_LEVELS)
    if v in names:
        return (0, names.index(v), "")
    try:
        return (1, float(v), "")
    except (TypeError, ValueError):
        return (2, 0.0, str(v))


def report(exp_dir: Path, out_dir: Path, report_dir: Path | None = None) -> Section:
    """E2, mixed traffic (paper §5.3): TTC, jerk and headway over MPR per volume (Fig. 8), CAV vs HDV (Fig. 9)."""
    exp = Results.open(exp_dir)
    b = Builder(exp.name, "E2 — mixed traffic: MPR × volume, CAV vs HDV (Figs. 8–9)", out_dir, report_dir, exp.gaps)
    b.text(parts.run_summary(exp))
    # Lazy: the summaries read one MPR x volume (all its seeds) at a time, never the whole run's steps.
    steps = exp.scan("steps", [*metrics.KEYS, "veh_id", "is_cav", "t_s", "d", "v", "a", "controlled", "ood", "shield_cut", *parts.SAFETY])
    if steps is None or metrics.rows(steps) == 0:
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
    levels = steps.select("mpr", "volume").unique().collect()
    mprs = sorted(levels["mpr"].unique().to_list())
    volumes = sorted(levels["volume"].unique().to_list(), key=_volume_key)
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
    # MPR 0 (every vehicle driven by IDM) is each volume's reference for whether the traffic drives.
    stalled = not_driving(fig8, "mpr", 0.0, by=["volume"]) if 0.0 in mprs else set()
    if stalled:
        b.text(not_driving_text(fig8, "mpr", 0.0, stalled, by=["volume"],
                                reference_label="MPR 0", against="MPR 0 of the same volume (every vehicle IDM)",
                                labels={m: f"MPR {m:g}" for m in mprs}, vehicles="vehicles"))
    header = ["MPR", "volume", "seeds", "reached line", "zone travel time [s]", "TTC mean [s]", "jerk mean [m/s³]",
              "TH mean [s]", "near-miss TTC<2 s", "throughput [veh/h]"]
    rows = [[marked(f"{r['mpr']:g}", (r["volume"], r["mpr"]) in stalled), r["volume"], r["seeds"], fmt_ci(r, "reached_line_share", 3, True),
             fmt_ci(r, "travel_time_mean", 1), fmt_ci(r, "ttc_mean"), fmt_ci(r, "jerk_mean"),
             fmt_ci(r, "time_headway_mean"), fmt_ci(r, "near_miss_2s", 3, True), fmt_ci(r, "throughput_veh_per_h", 0)]
            for r in fig8.iter_rows(named=True)]
    b.table("mpr_volume", fig8, "**All vehicles per MPR and volume** (mean over seeds [95 % t-interval]).\n\n"
            + markdown_table(header, rows))
    b.table("cav_hdv", fig9)
    parts.one_seed_note(fig8.with_columns(pl.format("MPR {} / {}", "mpr", "volume").alias("mpr")), b, "E2")
    return b.section()


EXPERIMENT = Experiment(NAME, "E2 — mixed traffic: MPR × volume, CAV vs HDV (Figs. 8–9)", run, report)
