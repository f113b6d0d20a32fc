"""What "its CAVs drive" means, defined once for every place that judges it: the promotion gate
(`models.registry`), `ilsg drive-check` and E2-E5's marks (`pipelines.evaluation.acceptance`,
`pipelines.experiments.driving`), and the warehouse's `drive_criteria` table behind the queries'
`drives` column. A vehicle that stands still has no conflict and no jerk, so a policy that stalls or
creeps looks safe by every safety metric: these criteria come before them.

Against a reference on the same demand (plain IDM in the same runs for the gate and E1; the
experiment's own reference in E2-E5):
- the CAVs reach the stop line: `reached_line_share` at least `REACHED_MIN` and at most
  `REACHED_MARGIN` below the reference's;
- they do not creep: the zone travel time at most `TRAVEL_TIME_RATIO` times the reference's;
and, for a policy judged on its own (the gate, drive-check), the safety law does not drive for it:
its `shield_share` (decisions the law v = min(a, a_IDM) cut by more than `metrics.SHIELD_CUT_MPS2`)
at most `SHIELD_MAX`. A missing value fails: a policy whose CAVs never reach the line has no travel
time to compare.
"""

from __future__ import annotations

#: At least this share of the eligible CAVs reach the stop line ...
REACHED_MIN = 0.95
#: ... and at most this far below the reference's share ...
REACHED_MARGIN = 0.02
#: ... in a zone travel time at most this many times the reference's.
TRAVEL_TIME_RATIO = 1.25
#: At most this share of its decisions may the safety law cut: one in ten (MPC, a model of the same
#: road, needs it for about 2 % on the quick run; plain IDM never, as the law is its own response).
SHIELD_MAX = 0.10


def reached_enough(reached) -> bool:
    return reached is not None and float(reached) >= REACHED_MIN


def reached_as_many(reached, ref_reached) -> bool:
    return reached is not None and ref_reached is not None \
        and float(reached) >= float(ref_reached) - REACHED_MARGIN - 1e-12


def fast_enough(travel_time, ref_travel_time) -> bool:
    return travel_time is not None and ref_travel_time is not None \
        and float(travel_time) <= TRAVEL_TIME_RATIO * float(ref_travel_time) + 1e-9


def within_shield_limit(share) -> bool:
    """Whether a policy drives on its own: its `shield_share` is known and at most `SHIELD_MAX`."""
    return share is not None and float(share) <= SHIELD_MAX + 1e-12


def drives(row: dict, reference: dict) -> bool:
    """Whether the CAVs of `row` (with `reached_line_share` and `travel_time_mean`) drive against
    `reference` on the same demand. Where this is false the row's safety metrics are those of
    vehicles that stall or creep, not a result."""
    reached = row.get("reached_line_share")
    return reached_enough(reached) and reached_as_many(reached, reference.get("reached_line_share")) \
        and fast_enough(row.get("travel_time_mean"), reference.get("travel_time_mean"))
