"""The metrics follow their definitions on a steps table built by hand."""

import polars as pl
import pytest

from pipelines import metrics


def _episode(method: str, seed: int, vehicles: int = 10) -> pl.DataFrame:
    rows = []
    for k in range(vehicles):
        for step in range(4):  # each vehicle enters at t = 10 + k and reaches the line 1.5 s later
            rows.append({"eval_id": f"{method}{seed}", "method": method, "mpr": 1.0, "volume": "medium",
                         "seed": seed, "variant": "default", "fault": "none", "veh_id": f"v{k}", "is_cav": True,
                         "t_s": 10.0 + k + 0.5 * step, "d": 30.0 - 10 * step, "v": 10.0, "a": 0.0,
                         "jerk": None if step == 0 else 0.0, "gap": None, "ttc": None, "time_headway": None})
    rows.append({**rows[0], "veh_id": "late", "t_s": 40.0, "d": 50.0, "jerk": None})  # still there at the end
    rows.append({**rows[0], "veh_id": "early", "t_s": 10.0, "d": 2.0, "jerk": None})  # there from the start
    return pl.DataFrame(rows, schema_overrides={c: pl.Float64 for c in ("jerk", "gap", "ttc", "time_headway")})


def test_throughput_travel_time_and_jerk():
    steps = pl.concat([_episode(m, s) for m in ("a", "b") for s in (0, 1)])
    coll = pl.DataFrame(schema={k: pl.String for k in ("eval_id", "method", "volume", "variant", "fault",
                                                       "collider", "victim")} | {"t_s": pl.Float64, "mpr": pl.Float64,
                                                                                  "seed": pl.Int64})
    per_method = metrics.summarize(steps, coll, ["method"], evaluated_s=100.0)
    per_episode = metrics.summarize(steps, coll, metrics.KEYS, evaluated_s=100.0)
    # 11 vehicles ("early" too) reach the line in each 100 s episode: 396 veh/h, whatever the grouping.
    assert per_method["throughput_veh_per_h"].to_list() == pytest.approx([396.0, 396.0])
    assert per_episode["throughput_veh_per_h"].to_list() == pytest.approx([396.0] * 4)
    # Travel time 1.5 s; "early" (already there when recording began) and "late" are left out.
    assert per_method["travel_time_mean"].to_list() == pytest.approx([1.5, 1.5])
    # A vehicle's first step has no jerk; the rest are 0.
    assert per_method["jerk_mean"].to_list() == [0.0, 0.0]
    assert per_method["collisions"].to_list() == [0, 0]
