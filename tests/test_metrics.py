"""The metrics follow their definitions on steps and vehicles tables built by hand."""

import polars as pl
import pytest

from pipelines import metrics

#: One episode's window and zone: recording from t = 10 s (warm-up 9.5 s + one step) to 100 s, a
#: 40 m approach whose last 30 m are the zone, free speed 10 m/s, a 20 s cycle: a vehicle is
#: eligible when the demand sends it after 9.5 s and by 100 − 4 − 20 = 76 s.
WINDOW = {"warmup_s": 9.5, "duration_s": 100.0, "step_s": 0.5, "zone_start_m": 30.0, "approach_length_m": 40.0,
          "free_speed_mps": 10.0, "cycle_s": 20.0, "evaluated_s": 90.5}
KEYS = {"mpr": 1.0, "volume": "medium", "variant": "default", "fault": "none"}


def _row(method, seed, veh, t, d, v=10.0, jerk=0.0, ttc=None, controlled=True, ood=False, shield_cut=0.0):
    return {"eval_id": f"{method}{seed}", "method": method, "seed": seed, **KEYS, "veh_id": veh, "is_cav": True,
            "t_s": t, "d": d, "v": v, "a": 0.0, "jerk": jerk, "gap": None, "ttc": ttc, "time_headway": None,
            "controlled": controlled, "ood": ood, "shield_cut": shield_cut}


def _vehicle(method, seed, veh, depart, zone=None, line=None):
    return {"eval_id": f"{method}{seed}", "method": method, "seed": seed, **KEYS, "veh_id": veh, "is_cav": True,
            "depart_s": depart, "inserted_s": depart if zone is not None else None, "zone_s": zone, "line_s": line}


def _episode(method: str, seed: int) -> tuple[list[dict], list[dict]]:
    steps, vehicles = [], []
    for k in range(10):  # sent at 10 + k, in the zone from 11 + k, over the line 1.5 s later
        steps += [_row(method, seed, f"v{k}", 11.0 + k + 0.5 * s, 30.0 - 10 * s, jerk=None if s == 0 else 0.0)
                  for s in range(4)]
        vehicles.append(_vehicle(method, seed, f"v{k}", 10.0 + k, 11.0 + k, 12.5 + k))
    steps.append(_row(method, seed, "late", 40.0, 25.0, jerk=None))  # still in the zone at the end: censored
    vehicles.append(_vehicle(method, seed, "late", 38.0, 40.0))
    # Sent during the warm-up, in the zone before recording began: not eligible, not entered; its
    # crossing at 10 s is in the recorded window, so it counts for throughput.
    steps.append(_row(method, seed, "early", 10.0, 2.0, jerk=None))
    vehicles.append(_vehicle(method, seed, "early", 5.0, 8.0, 10.0))
    # Stands still for 25 s (longer than the 20 s cycle) from t = 20, never reaches the line.
    steps += [_row(method, seed, "stall", 20.0 + 0.5 * s, 20.0, v=0.0, jerk=None if s == 0 else 0.0)
              for s in range(51)]
    vehicles.append(_vehicle(method, seed, "stall", 18.0, 20.0))
    # Sent at 30 s but kept off the zone (behind the stalled one): eligible, never reached the line.
    vehicles.append(_vehicle(method, seed, "blocked", 30.0))
    return steps, vehicles


def _tables(steps_rows, vehicle_rows):
    steps = pl.DataFrame(steps_rows or [_row("-", 0, "-", 0.0, 0.0)],
                         schema_overrides={c: pl.Float64 for c in ("jerk", "gap", "ttc", "time_headway")})
    steps = steps if steps_rows else steps.clear()
    vehicles = pl.DataFrame(vehicle_rows, schema_overrides={c: pl.Float64 for c in ("inserted_s", "zone_s", "line_s")})
    coll = pl.DataFrame(schema={k: pl.String for k in ("eval_id", "method", "volume", "variant", "fault",
                                                       "collider", "victim")} | {"t_s": pl.Float64, "mpr": pl.Float64,
                                                                                  "seed": pl.Int64})
    episodes = pl.DataFrame([{"eval_id": e, **WINDOW} for e in vehicles["eval_id"].unique().to_list()])
    return steps, vehicles, coll, episodes


def _summary(steps_rows, vehicle_rows, by=("method",)) -> pl.DataFrame:
    return metrics.summarize(*_tables(steps_rows, vehicle_rows), list(by))


def _all(pairs):
    pairs = list(pairs)
    return [r for p in pairs for r in p[0]], [r for p in pairs for r in p[1]]


def test_throughput_zone_travel_time_reached_and_stopped_shares():
    steps, vehicles = _all(_episode(m, s) for m in ("a", "b") for s in (0, 1))
    per_method = _summary(steps, vehicles)
    per_episode = _summary(steps, vehicles, metrics.KEYS)
    # 11 vehicles ("early" too) cross the line inside each 90.5 s window.
    assert per_method["throughput_veh_per_h"].to_list() == pytest.approx([11 * 3600 / 90.5] * 2)
    assert per_episode["throughput_veh_per_h"].to_list() == pytest.approx([11 * 3600 / 90.5] * 4)
    # Eligible: the ten, "late", "stall" and "blocked"; "early" was sent during the warm-up.
    assert per_episode["eligible"].to_list() == [13] * 4 and per_episode["entered"].to_list() == [12] * 4
    assert per_method["reached_line_share"].to_list() == pytest.approx([10 / 13] * 2)
    assert per_method["stopped_share"].to_list() == pytest.approx([1 / 13] * 2)
    # Each seed's "v0" … "stall" are other vehicles: 13 with steps per episode, 26 per method.
    assert per_episode["vehicles"].to_list() == [13] * 4 and per_method["vehicles"].to_list() == [26] * 2
    # Zone travel time of every vehicle that entered after the warm-up (in time to cross); the two
    # still in the zone at 100 s count with their time so far (60 s and 80 s), not dropped.
    assert per_method["travel_time_mean"].to_list() == pytest.approx([(10 * 1.5 + 60.0 + 80.0) / 12] * 2)
    assert per_method["travel_time_censored_share"].to_list() == pytest.approx([2 / 12] * 2)
    # A vehicle's first step has no jerk; the rest are 0.
    assert per_method["jerk_mean"].to_list() == [0.0, 0.0]
    assert per_method["collisions"].to_list() == [0, 0]


def test_a_vehicle_sent_too_late_to_cross_is_not_held_against_the_method():
    steps, vehicles = _episode("a", 0)
    vehicles.append(_vehicle("a", 0, "last", 80.0, 90.0))  # 80 + 4 + 20 > 100: not eligible
    steps.append(_row("a", 0, "last", 90.0, 28.0, jerk=None))
    out = _summary(steps, vehicles).row(0, named=True)
    assert out["eligible"] == 13 and out["entered"] == 13 and out["reached_line_share"] == pytest.approx(10 / 13)
    # It entered the zone at 90 s, too late to cross it and wait out a cycle: not timed either.
    assert out["travel_time_mean"] == pytest.approx((10 * 1.5 + 60.0 + 80.0) / 12)


def test_a_stall_that_keeps_every_vehicle_out_of_the_zone_reaches_nothing():
    """A policy that stops its first CAV at the zone's start blocks the lane: the others never
    enter the zone, so zone-based metrics see almost nothing — the demand's schedule still counts."""
    vehicles = [_vehicle("stall", 0, f"v{k}", 10.0 + 5 * k) for k in range(10)]
    out = _summary([], vehicles).row(0, named=True)
    assert out["eligible"] == 10 and out["reached_line_share"] == 0.0 and out["vehicle_steps"] == 0
    assert out["ood_share"] == 0.0 and out["travel_time_mean"] is None


def test_near_miss_rates_over_the_steps_where_ttc_is_defined():
    steps, vehicles = _episode("a", 0)
    for r, ttc in zip(steps[:8], [1.0, 0.4, 5.0, 40.0, None, None, None, None]):
        r["ttc"] = ttc
    out = _summary(steps, vehicles).row(0, named=True)
    # 4 steps with TTC: two under 2 s, one under 0.5 s; the all-steps shares keep every step.
    assert out["near_miss_2s"] == pytest.approx(2 / 4) and out["near_miss_05s"] == pytest.approx(1 / 4)
    assert out["near_miss_2s_all_steps"] == pytest.approx(2 / len(steps))
    assert out["ttc_cap_share"] == pytest.approx(1 / 4)  # 40 s is above the 30 s cap
    assert out["ttc_mean"] == pytest.approx((1.0 + 0.4 + 5.0 + 30.0) / 4)
    # Without any TTC-defined step the rates are undefined, not 0 %.
    out = _summary(*_episode("b", 0)).row(0, named=True)
    assert out["near_miss_2s"] is None and out["near_miss_2s_all_steps"] == 0.0


def test_ood_share_is_the_share_of_decisions_out_of_support():
    steps, vehicles = _episode("a", 0)
    for r in steps[:6]:
        r["ood"] = True
    steps[0]["controlled"] = False  # a step nobody decided does not count, even flagged
    out = _summary(steps, vehicles).row(0, named=True)
    assert out["ood_share"] == pytest.approx(5 / (len(steps) - 1))
    # A method that decides nothing (IDM, GLOSA) has no decision out of support.
    for r in steps:
        r["controlled"], r["ood"] = False, False
    assert _summary(steps, vehicles)["ood_share"].to_list() == [0.0]


def test_shield_share_counts_the_decisions_the_safety_law_cut_by_more_than_the_threshold():
    steps, vehicles = _episode("a", 0)
    cut = metrics.SHIELD_CUT_MPS2
    for r, c in zip(steps[:8], [cut + 0.01, 2.6, 7.1, cut + 1e-3, cut, cut - 0.2, 0.05, 3.0]):
        r["shield_cut"] = c
    steps[7]["controlled"] = False  # the law never overrides a step nobody decided; it does not count
    out = _summary(steps, vehicles).row(0, named=True)
    # Four cuts above the threshold; one at it, two below and one undecided do not count.
    assert out["shield_share"] == pytest.approx(4 / (len(steps) - 1))
    for r in steps:
        r["controlled"] = False
    assert _summary(steps, vehicles)["shield_share"].to_list() == [0.0]


def test_emergency_braking_counts_braking_at_the_bound_of_the_command_or_harder():
    steps, vehicles = _episode("a", 0)
    b = metrics.EMERGENCY_DECEL
    # A CAV's command is clipped at −b, and SUMO's rounding leaves it a little above: both count,
    # as does SUMO's own emergency braking beyond it; strong braking short of the bound does not.
    for r, a in zip(steps[:6], [-b, -b + 2e-6, -7.3, -b + 0.5 * metrics.EMERGENCY_TOL, -b + 0.1, -3.0]):
        r["a"] = a
    summary = _summary(steps, vehicles)
    assert summary["emergency_braking"].to_list() == [4]
    # ... and their share of the vehicle-steps, the figure that compares across traffic volumes.
    assert summary["emergency_braking_share"].to_list() == [pytest.approx(4 / summary["vehicle_steps"][0])]


def _varied(method: str, seed: int) -> tuple[list[dict], list[dict]]:
    """An episode whose TTC, jerk, headway and decisions differ from step to step and seed to seed."""
    steps, vehicles = _episode(method, seed)
    for i, r in enumerate(steps):
        r["ttc"] = None if i % 3 == 0 else 0.3 + ((7 * i + 3 * seed + len(method)) % 50) * 0.71
        r["jerk"] = None if r["jerk"] is None else ((5 * i + seed) % 13) * 0.37 - 2.0
        r["time_headway"] = None if i % 4 == 0 else ((3 * i + seed) % 17) * 0.9
        r["is_cav"] = i % 5 != 0
        r["ood"] = i % 7 == 0
    return steps, vehicles


def test_the_episodes_taken_a_part_at_a_time_give_the_whole_tables_to_the_bit():
    """`summarize` takes the episodes a share of `by`'s episode keys at a time (the group-by over
    every episode's steps at once peaks at about 2.7 times them); every group lies in one part,
    so each `by` gives exactly what the whole steps give in one go."""
    steps, vehicles = _all(_varied(m, s) for m in ("a", "b", "c") for s in (0, 1, 2))
    # An episode whose policy kept every vehicle out of the zone: vehicles and decisions, no steps.
    vehicles += [_vehicle("stall", 0, f"v{k}", 10.0 + 5 * k) for k in range(10)]
    tables = _tables(steps, vehicles)
    # The evaluation's decisions table: one row per episode with its keys, window and decisions.
    keys = tables[1].select(metrics.KEYS).unique("eval_id")
    episodes = keys.join(tables[3], on="eval_id").with_columns(
        pl.col("seed").add(3).alias("decisions"), pl.col("seed").add(1).mul(0.01).alias("decision_time_s"))
    coll = pl.DataFrame([{**KEYS, "eval_id": "b1", "method": "b", "seed": 1, "t_s": 20.0, "collider": "v3",
                          "victim": "stall", "type": "collision", "lane": "0"}])
    for by in ([*metrics.KEYS, "is_cav"], ["method", "mpr", "volume", "variant", "fault", "is_cav"], ["method"],
               ["mpr", "volume", "seed"], ["seed", "is_cav"]):
        parts = metrics.episode_parts(episodes, by)
        assert parts is not None and len(parts) == (10 if "eval_id" in by else 4 if "method" in by else 3)
        for c in (tables[2], coll):
            whole = metrics._summarize(tables[0], tables[1], c, episodes, by)
            assert metrics.summarize(tables[0], tables[1], c, episodes, by).equals(whole), by
            # Lazy steps (an evaluation's, on disk) are read a part at a time, to the same table.
            assert metrics.summarize(tables[0].lazy(), tables[1], c, episodes, by).equals(whole), by
    assert metrics.summarize(tables[0], tables[1], coll, episodes, ["method"])["collisions"].to_list() == [0, 1, 0, 0]
    # Without the keys in the episodes table (or with steps of an episode it does not name) the
    # steps are taken whole.
    assert metrics.episode_parts(tables[3], ["method"]) is None
    fewer = episodes.filter(pl.col("eval_id") != "c2")
    for steps in (tables[0], tables[0].lazy()):
        assert metrics.summarize(steps, tables[1], coll, fewer, ["method"]).equals(
            metrics._summarize(tables[0], tables[1], coll, fewer, ["method"]))
