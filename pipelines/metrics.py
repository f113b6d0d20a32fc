"""The evaluation metrics, each defined once here (and in the README): per vehicle-step rows in,
per episode and per (method, scenario) summaries out, for CAVs and HDVs separately.

- TTC (s): gap / (v − v_leader) while closing on a leader (`rewards.time_to_collision`);
  statistics over the steps where it is defined, values above `TTC_CAP_S` counted as the cap
  (beyond it there is no conflict to speak of).
- jerk (m/s³): |Δa| / Δt between consecutive steps of a vehicle.
- time headway (s): gap / v with a leader and v > 0.1 m/s, capped at `HEADWAY_CAP_S`.
- near-miss rates: share of vehicle-steps with TTC < 2 s and < 0.5 s (paper Table 4).
- collisions: SUMO's collision events involving a vehicle of the group.
- emergency braking: vehicle-steps decelerating harder than the IDM's 4.5 m/s².
- travel time (s): from the first step on the study approach to the stop line, for vehicles
  that enter the approach after recording starts and reach the line before it ends; stops:
  times a vehicle comes to v < 0.1 m/s after moving.
- throughput (veh/h): vehicles reaching the stop line per hour of evaluated time, per episode.
- decisions per second: controller decisions per second of controller time.
Mean, standard deviation and coefficient of variation (CV = std / mean) as in Table 4.
"""

from __future__ import annotations

import polars as pl

TTC_CAP_S = 30.0
HEADWAY_CAP_S = 10.0
EMERGENCY_DECEL = 4.5
STOP_SPEED = 0.1
#: A vehicle whose last step on the approach was this close to the stop line reached it
#: (at 14 m/s a vehicle covers 7 m per 0.5 s step).
REACHED_D_M = 7.5
KEYS = ["eval_id", "method", "mpr", "volume", "seed", "variant", "fault"]


def _stats(expr: pl.Expr, name: str) -> list[pl.Expr]:
    mean = expr.mean()
    std = expr.std()
    return [mean.alias(f"{name}_mean"), std.alias(f"{name}_std"), (std / mean).alias(f"{name}_cv")]


def vehicle_table(steps: pl.DataFrame) -> pl.DataFrame:
    """One row per vehicle: whether it reached the stop line, its travel time and its stops."""
    v = pl.col("v").sort_by("t_s")
    # Still on the approach when the episode ends: not reached. Already on it when recording
    # began: its travel time is unknown (the part before the warm-up's end was not recorded).
    bounds = [pl.col("t_s").min().over("eval_id").alias("_start"), pl.col("t_s").max().over("eval_id").alias("_end")]
    return steps.with_columns(*bounds).group_by([*KEYS, "veh_id", "is_cav"]).agg(
        ((pl.col("d").min() < REACHED_D_M) & (pl.col("t_s").max() < pl.col("_end").first())).alias("reached"),
        pl.when(pl.col("t_s").min() > pl.col("_start").first())
        .then(pl.col("t_s").max() - pl.col("t_s").min()).otherwise(None).alias("travel_time_s"),
        ((v < STOP_SPEED) & (v.shift(1) >= STOP_SPEED)).sum().alias("stops"),
    )


def summarize(steps: pl.DataFrame, collisions: pl.DataFrame, by: list[str], evaluated_s: float,
              decisions: pl.DataFrame | None = None) -> pl.DataFrame:
    """Metrics per group `by` (e.g. KEYS + is_cav for episodes, method + scenario for a table)."""
    ttc = pl.col("ttc").clip(upper_bound=TTC_CAP_S)
    thw = pl.col("time_headway").clip(upper_bound=HEADWAY_CAP_S)
    jerk = pl.col("jerk").abs().drop_nulls()  # a vehicle's first step has no previous acceleration
    per = steps.group_by(by).agg(
        pl.len().alias("vehicle_steps"),
        pl.col("veh_id").n_unique().alias("vehicles"),
        *_stats(ttc.drop_nulls(), "ttc"),
        *_stats(jerk, "jerk"),
        *_stats(thw.drop_nulls(), "time_headway"),
        ((pl.col("ttc") < 2.0).sum() / pl.len()).alias("near_miss_2s"),
        ((pl.col("ttc") < 0.5).sum() / pl.len()).alias("near_miss_05s"),
        (pl.col("a") < -EMERGENCY_DECEL - 1e-6).sum().alias("emergency_braking"),
    )
    veh = vehicle_table(steps).group_by(by).agg(
        pl.col("travel_time_s").filter(pl.col("reached")).mean().alias("travel_time_mean"),
        pl.col("stops").mean().alias("stops_mean"),
        pl.col("reached").sum().alias("reached"),
    )
    episodes = steps.group_by(by).agg(pl.struct(KEYS).n_unique().alias("_episodes"))
    out = per.join(veh, on=by, how="left").join(episodes, on=by, how="left").with_columns(
        (pl.col("reached") / (evaluated_s * pl.col("_episodes") / 3600.0)).alias("throughput_veh_per_h"),
    ).drop("_episodes")
    coll = _collisions(steps, collisions, by)
    out = out.join(coll, on=by, how="left").with_columns(pl.col("collisions").fill_null(0))
    if decisions is not None and decisions.height:
        dec_keys = [k for k in by if k in decisions.columns]
        dec = decisions.group_by(dec_keys).agg(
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
