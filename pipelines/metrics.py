"""The evaluation metrics, each defined once here (and in the README): per vehicle-step rows in,
per episode and per (method, scenario) summaries out, for CAVs and HDVs separately.

Every metric is taken over the control zone (`pipelines.support`): the harness records only the
vehicle-steps between the zone's start and the stop line, after the warm-up, for every method.
Safety (as the paper's Table 4 defines it):
- TTC (s): gap / (v − v_leader) while closing on a leader (`rewards.time_to_collision`);
  statistics over the steps where it is defined, values above `TTC_CAP_S` counted as the cap
  (beyond it there is no conflict to speak of); `ttc_cap_share` says how many the cap touched.
- near-miss rates `near_miss_2s`, `near_miss_05s`: share of the steps where TTC is defined (the
  vehicle closes on a leader) with TTC < 2 s, < 0.5 s — the paper's 30–83 % only make sense so;
  null where TTC is never defined. The share of *all* steps is kept beside it as
  `near_miss_2s_all_steps`, `near_miss_05s_all_steps`.
- time headway (s): gap / v with a leader and v > 0.1 m/s, capped at `HEADWAY_CAP_S`
  (`time_headway_cap_share`: the share the cap touched).
- jerk (m/s³): |Δa| / Δt between consecutive steps of a vehicle.
- collisions: SUMO's collision events involving a vehicle of the group; emergency braking:
  vehicle-steps braking at the IDM's maximum deceleration b = 4.5 m/s² or harder (within
  `EMERGENCY_TOL`). A CAV's command is bounded at −4.5, so "harder than 4.5" could never count a
  controller that brakes as hard as it may; at the bound is where it shows. `emergency_braking`
  is their count; `emergency_braking_share` their share of the group's vehicle-steps, the figure
  to compare across volumes, MPRs and episode lengths (a count grows with the traffic).
Driving — metrics a stalled or creeping vehicle cannot win:
- `reached_line_share`: of the vehicles the demand sent onto the study approach after the
  warm-up early enough to cross the whole approach at free speed and wait out one full signal
  cycle before the episode ends (the eligible ones), the share that reached the stop line. The
  demand's schedule decides, not the zone entry: a vehicle that a stalled queue kept out of the
  zone (or off the road) counts, and did not reach the line;
- `stopped_share`: of the same vehicles, the share that stood still (v < 0.1 m/s) in the zone
  for more than one full cycle at a stretch;
- `travel_time_mean` (s): time in the zone, from the first step inside it to the last before
  the stop line, of every vehicle that entered it after the warm-up early enough to cross it at
  free speed and wait out one cycle before the episode ends; a vehicle still in the zone when
  the episode ends counts with its time so far (a lower bound), never dropped —
  `travel_time_censored_share` is their share. (`entered` counts every vehicle that entered the
  zone after the warm-up, the last seconds' ones too.);
- stops: times a vehicle comes to v < 0.1 m/s after moving; throughput (veh/h): vehicles
  reaching the stop line per hour of evaluated time, per episode.
Controllers:
- `ood_share`: share of a controller's decisions whose observation had a feature outside the
  policy's training support (clipped into it before the policy saw it); 0 for methods that were
  not learned or decide nothing (IDM, GLOSA), by definition;
- `shield_share`: share of a controller's decisions whose acceleration the safety law cut by more
  than `SHIELD_CUT_MPS2` for the leader or the signal (`harness.shield_cut`): how often the law,
  not the controller, drove. A controller that floors it and lets the law brake for it at every
  queue keeps a good TTC (the law's) and shows here; 0 for IDM and GLOSA, by definition;
- decisions per second: controller decisions per second of controller time.
Mean, standard deviation and coefficient of variation (CV = std / mean) as in Table 4.

Inputs, as `pipelines.evaluation.runs` writes them: the steps (steps.parquet); `vehicles`
(vehicles.parquet: per vehicle of the study approach, its scheduled `depart_s`, `inserted_s`,
`zone_s` when it entered the zone and `line_s` its last step before the stop line, null where it
never happened); `episodes` (decisions.parquet: one row per episode with `EPISODE_COLUMNS` and the
controller's `decisions` and `decision_time_s`).
"""

from __future__ import annotations

from collections.abc import Iterator

import polars as pl

from pipelines import features as F

TTC_CAP_S = 30.0
HEADWAY_CAP_S = 10.0
#: Braking counted as emergency (m/s²): the bound of a controller's command, the IDM's b (Table 2).
EMERGENCY_DECEL = -F.ACTION_LOW
#: How close to −EMERGENCY_DECEL a recorded acceleration counts as braking at the bound (m/s²):
#: above the rounding of SUMO's speeds over a step (about 1e-5), far below anything felt.
EMERGENCY_TOL = 0.01
STOP_SPEED = 0.1
#: A cut of the safety law worth counting (m/s²): about what a passenger notices as a change of
#: acceleration, well above the rounding of a command that only grazes the law's bound.
SHIELD_CUT_MPS2 = 0.5
NEAR_MISS_S = {"2s": 2.0, "05s": 0.5}
#: A vehicle whose last step on the approach was this close to the stop line reached it
#: (at 14 m/s a vehicle covers 7 m per 0.5 s step).
REACHED_D_M = 7.5
#: The per-episode metrics that are shares (of steps, decisions or vehicles), in [0, 1]. Every
#: metric's t-interval over seeds is clipped at 0 below, and these ones' at 1 above too (the
#: report's tables, and the warehouse's `evaluation_intervals` through its `metric_range` table):
#: with two seeds' t(0.975, 1) = 12.7 it would otherwise read "108 % of the CAVs reached the line".
SHARES = ("reached_line_share", "stopped_share", "travel_time_censored_share", "ood_share", "shield_share",
          *[f"near_miss_{k}{s}" for k in NEAR_MISS_S for s in ("", "_all_steps")],
          "ttc_cap_share", "time_headway_cap_share", "emergency_braking_share")
KEYS = ["eval_id", "method", "mpr", "volume", "seed", "variant", "fault"]
#: A vehicle of one episode: `eval_id` is the episode's hash of its method, scenario, fault and site
#: (`EpisodeSpec.eval_id`), so it fixes every other key, and `vehicle_table` sorts and windows a
#: vehicle's steps by it and the vehicle's id alone — with the seven keys' strings as well it took
#: twice the time and 2.4 times the memory (2.35 M steps of paper-size episodes: 1.8 against 0.9 s,
#: +775 against +324 MB; the same table to the bit).
VEHICLE = ["eval_id", "veh_id"]
#: What each episode's row in `episodes` must hold for the driving metrics.
EPISODE_COLUMNS = ["eval_id", "warmup_s", "duration_s", "step_s", "zone_start_m", "approach_length_m",
                   "free_speed_mps", "cycle_s", "evaluated_s"]


def _stats(expr: pl.Expr, name: str) -> list[pl.Expr]:
    mean = expr.mean()
    std = expr.std()
    return [mean.alias(f"{name}_mean"), std.alias(f"{name}_std"), (std / mean).alias(f"{name}_cv")]


def vehicle_table(steps: pl.DataFrame, vehicles: pl.DataFrame, episodes: pl.DataFrame) -> pl.DataFrame:
    """One row per vehicle of the study approach: whether it was eligible and reached the stop line,
    whether it entered the zone after the warm-up and its zone travel time (censored at the
    episode's end), and its longest standstill in the zone."""
    window = episodes.select(EPISODE_COLUMNS).unique("eval_id")
    runs = (steps.select(*VEHICLE, "t_s", "v").sort(*VEHICLE, "t_s")
            .with_columns((pl.col("v") < STOP_SPEED).alias("_still")))
    # Standstills as runs of consecutive still steps (each recorded step is one decision interval);
    # stops as the moves from moving to still.
    runs = runs.with_columns(
        (pl.col("_still") != pl.col("_still").shift(1)).fill_null(True).cum_sum().over(VEHICLE).alias("_run"),
        (pl.col("_still") & ~pl.col("_still").shift(1).fill_null(True)).over(VEHICLE).alias("_stop"))
    still = (runs.filter(pl.col("_still")).group_by([*VEHICLE, "_run"]).agg(pl.len().alias("_n"))
             .group_by(VEHICLE).agg(pl.col("_n").max().alias("_longest")))
    stops = runs.group_by(VEHICLE).agg(pl.col("_stop").sum().alias("stops"))
    per = (vehicles.join(window, on="eval_id", how="left").join(still, on=VEHICLE, how="left")
           .join(stops, on=VEHICLE, how="left"))
    reached = pl.col("line_s").is_not_null()
    entered = pl.col("zone_s") > pl.col("warmup_s")
    # Scheduled by the demand after the warm-up, early enough to cross the whole approach at free
    # speed and wait out one cycle: a vehicle a stalled queue kept out of the zone, or off the
    # road, still counts — and did not reach the line.
    eligible = (pl.col("depart_s") > pl.col("warmup_s")) & (
        pl.col("depart_s") + pl.col("approach_length_m") / pl.col("free_speed_mps") + pl.col("cycle_s")
        <= pl.col("duration_s"))
    # Timed in the zone: entered after the warm-up, early enough to cross it at free speed and wait
    # out one cycle (one that entered in the last seconds could not have finished, whatever it did).
    timed = entered & (pl.col("zone_s") + pl.col("zone_start_m") / pl.col("free_speed_mps") + pl.col("cycle_s")
                       <= pl.col("duration_s"))
    longest = pl.col("_longest").fill_null(0) * pl.col("step_s")
    return per.with_columns(
        reached.alias("reached"), (reached & (pl.col("line_s") > pl.col("warmup_s"))).alias("reached_in_window"),
        entered.fill_null(False).alias("entered"), eligible.alias("eligible"), timed.fill_null(False).alias("timed"),
        pl.when(timed).then(pl.when(reached).then(pl.col("line_s")).otherwise(pl.col("duration_s"))
                            - pl.col("zone_s")).otherwise(None).alias("travel_time_s"),
        (timed & ~reached).fill_null(False).alias("censored"),
        longest.alias("longest_standstill_s"),
        (longest > pl.col("cycle_s")).alias("stopped_long"),
        pl.col("stops").fill_null(0),
    ).drop("_longest", *[c for c in EPISODE_COLUMNS if c != "eval_id"])


def summarize(steps: pl.DataFrame | pl.LazyFrame, vehicles: pl.DataFrame, collisions: pl.DataFrame,
              episodes: pl.DataFrame, by: list[str]) -> pl.DataFrame:
    """Metrics per group `by` (e.g. KEYS + is_cav for episodes, method + scenario for a table);
    `vehicles` and `episodes` are the tables described in the module docstring; `steps` in memory
    or lazy (an evaluation's steps on disk, `evaluation.runs.EvaluationResult`).

    A group's episodes share the values of `by`'s episode keys (those of `KEYS`), so the episodes
    are taken a share of those values at a time (`episode_parts`, `steps_of`): the group-by over
    the steps' string keys peaks at about 2.7 times the steps it is given (+930 MB over 2.35 M
    steps of paper-size episodes taken whole; README "Evaluation in SUMO",
    docs/measurements/evaluation_memory.py), and lazy steps are never all read at once.
    Each group's rows reach its aggregations in the same order either way, so the tables are the
    same to the bit (tests/test_metrics.py)."""
    parts = episode_parts(episodes, by)
    if parts is not None and len(parts) > 1:
        lazy, frames, seen = steps.lazy(), [], 0
        for ids, part in steps_of(lazy, parts):
            seen += part.height
            frames.append(_summarize(part, _own(vehicles, ids), _own(collisions, ids), _own(episodes, ids), by))
        if seen == rows(lazy):
            return join_parts(frames, by)
        # Steps of an episode `episodes` does not name: the whole at once.
    whole = steps.collect() if isinstance(steps, pl.LazyFrame) else steps
    return _summarize(whole, vehicles, collisions, episodes, by)


def join_parts(frames: list[pl.DataFrame], by: list[str]) -> pl.DataFrame:
    """The summaries of disjoint parts of the episodes as one table, in the order of `by`."""
    return pl.concat(frames, how="vertical_relaxed").sort(by)


def steps_of(steps: pl.LazyFrame, parts: list[pl.Series]) -> Iterator[tuple[pl.Series, pl.DataFrame]]:
    """Each part's `eval_id`s and its steps, read one part at a time in the order of `steps` (a
    scan of parquet files skips those whose `eval_id` statistics rule them out)."""
    for ids in parts:
        yield ids, steps.filter(pl.col("eval_id").is_in(ids.implode())).collect()


def rows(steps: pl.LazyFrame) -> int:
    """How many rows (a scan of parquet files reads it from their metadata)."""
    return steps.select(pl.len()).collect().item()


def _own(df: pl.DataFrame, ids: pl.Series) -> pl.DataFrame:
    return df.filter(pl.col("eval_id").is_in(ids.implode())) if "eval_id" in df.columns else df


def episode_parts(episodes: pl.DataFrame, by: list[str]) -> list[pl.Series] | None:
    """The episodes' `eval_id`s cut so that no group of `by` spans two parts: one part per value of
    `by`'s episode keys (each episode its own where `by` holds `eval_id`); None where `episodes`
    does not hold those keys or `by` has none."""
    keys = [k for k in KEYS if k in by]
    if not keys or not {"eval_id", *keys} <= set(episodes.columns):
        return None
    table = episodes.select(*dict.fromkeys(["eval_id", *keys])).unique("eval_id", maintain_order=True)
    return [part["eval_id"] for part in table.partition_by(keys, maintain_order=True)]


def _summarize(steps: pl.DataFrame, vehicles: pl.DataFrame, collisions: pl.DataFrame, episodes: pl.DataFrame,
               by: list[str]) -> pl.DataFrame:
    ttc = pl.col("ttc").clip(upper_bound=TTC_CAP_S)
    thw = pl.col("time_headway").clip(upper_bound=HEADWAY_CAP_S)
    jerk = pl.col("jerk").abs().drop_nulls()  # a vehicle's first step has no previous acceleration
    defined = pl.col("ttc").is_not_null().sum()
    near = [e for k, s in NEAR_MISS_S.items() for e in (
        pl.when(defined > 0).then((pl.col("ttc") < s).sum() / defined).otherwise(None).alias(f"near_miss_{k}"),
        ((pl.col("ttc") < s).sum() / pl.len()).alias(f"near_miss_{k}_all_steps"))]
    controlled = pl.col("controlled").sum()
    at_bound = pl.col("a") <= -EMERGENCY_DECEL + EMERGENCY_TOL
    per = steps.group_by(by).agg(
        pl.len().alias("vehicle_steps"),
        pl.struct(VEHICLE).n_unique().alias("vehicles"),  # the demand's ids repeat across seeds
        *_stats(ttc.drop_nulls(), "ttc"),
        pl.when(defined > 0).then((pl.col("ttc") > TTC_CAP_S).sum() / defined).otherwise(None).alias("ttc_cap_share"),
        *_stats(jerk, "jerk"),
        *_stats(thw.drop_nulls(), "time_headway"),
        (pl.col("time_headway") > HEADWAY_CAP_S).sum().truediv(pl.col("time_headway").count())
        .alias("time_headway_cap_share"),
        *near,
        at_bound.sum().alias("emergency_braking"),
        at_bound.mean().alias("emergency_braking_share"),
        pl.when(controlled > 0).then((pl.col("ood") & pl.col("controlled")).sum() / controlled)
        .otherwise(0.0).alias("ood_share"),
        pl.when(controlled > 0).then((pl.col("controlled") & (pl.col("shield_cut") > SHIELD_CUT_MPS2)).sum()
                                     / controlled).otherwise(0.0).alias("shield_share"),
    )
    veh = vehicle_table(steps, vehicles, episodes).group_by(by).agg(
        pl.col("entered").sum().alias("entered"),
        pl.col("eligible").sum().alias("eligible"),
        pl.col("reached_in_window").sum().alias("reached"),
        pl.when(pl.col("eligible").sum() > 0)
        .then((pl.col("reached") & pl.col("eligible")).sum() / pl.col("eligible").sum()).otherwise(None)
        .alias("reached_line_share"),
        pl.when(pl.col("eligible").sum() > 0)
        .then((pl.col("stopped_long") & pl.col("eligible")).sum() / pl.col("eligible").sum()).otherwise(None)
        .alias("stopped_share"),
        pl.col("travel_time_s").mean().alias("travel_time_mean"),
        pl.when(pl.col("timed").sum() > 0).then(pl.col("censored").sum() / pl.col("timed").sum())
        .otherwise(None).alias("travel_time_censored_share"),
        pl.col("stops").filter(pl.col("entered")).mean().alias("stops_mean"),
    )
    # Every group the demand had vehicles for, even one none of whose vehicles ever reached the
    # zone (a policy that stalled them all upstream): its steps-based metrics are empty.
    hours = (vehicles.select(*dict.fromkeys([*by, "eval_id"])).unique()
             .join(episodes.select("eval_id", "evaluated_s").unique("eval_id"), on="eval_id", how="left")
             .group_by(by).agg((pl.col("evaluated_s").sum() / 3600.0).alias("_hours")))
    out = (veh.join(per, on=by, how="full", coalesce=True).join(hours, on=by, how="left")
           .with_columns(pl.col("vehicle_steps").fill_null(0), pl.col("vehicles").fill_null(0),
                         pl.col("ood_share").fill_null(0.0), pl.col("shield_share").fill_null(0.0),
                         (pl.col("reached") / pl.col("_hours")).alias("throughput_veh_per_h"))
           .drop("_hours"))
    coll = _collisions(steps, collisions, by)
    out = out.join(coll, on=by, how="left").with_columns(pl.col("collisions").fill_null(0))
    if "decisions" in episodes.columns and episodes.height:
        dec_keys = [k for k in by if k in episodes.columns]
        dec = episodes.group_by(dec_keys).agg(
            (pl.col("decisions").sum() / pl.col("decision_time_s").sum()).alias("decisions_per_s"),
            (1000 * pl.col("decision_time_s").sum() / pl.col("decisions").sum()).alias("ms_per_decision"),
        )
        out = out.join(dec, on=dec_keys, how="left")
    return out.sort(by)


def _collisions(steps: pl.DataFrame, collisions: pl.DataFrame, by: list[str]) -> pl.DataFrame:
    """Collision events whose collider or victim is a vehicle of the group (counted once per event)."""
    if collisions.height == 0:
        return steps.select(by).unique().with_columns(pl.lit(0, dtype=pl.UInt32).alias("collisions"))
    who = steps.select([*KEYS, "veh_id", *[b for b in by if b not in KEYS and b != "veh_id"]]).unique()
    events = collisions.with_columns(
        pl.min_horizontal("collider", "victim").alias("a"), pl.max_horizontal("collider", "victim").alias("b"))
    parties = pl.concat([events.select(*KEYS, "t_s", "a", "b", pl.col(side).alias("veh_id")) for side in ("a", "b")])
    hits = parties.join(who, on=[*KEYS, "veh_id"], how="inner")
    return hits.unique([*by, "t_s", "a", "b"]).group_by(by).agg(pl.len().alias("collisions"))
