"""Whether E1's learned policies drive: the acceptance check of the main job's output (the
"policies that drive" issue), read from E1's table (`ilsg sql --query method_comparison`).

For each learned method (CRR, BC, BCQ, TD3), beside plain IDM in the same runs:
- its CAVs reach the stop line: `reached_line_share` ≥ `REACHED_MIN` and at most
  `REACHED_MARGIN` below IDM's;
- they do not creep: the zone travel time at most `TRAVEL_TIME_RATIO` × IDM's;
- no collision;
- it drives, not the safety law: `shield_share` ≤ `SHIELD_MAX` (the share of its decisions the law
  v = min(a, a_IDM) cut by more than `metrics.SHIELD_CUT_MPS2`; a policy that floors it and lets
  the law brake at every queue has the law's TTC, not its own);
- an offline policy stays in its data: `ood_share` ≤ `OOD_MAX`;
and CRR, the paper's method, is no worse than IDM on mean jerk and on the near-miss rate (TTC < 2 s).
A policy that stalls fails here whatever its TTC. This is a check of results, not a timed test:
`ilsg drive-check` runs it on the warehouse and exits 1 when a criterion fails. `drives` holds any
table row to the first three criteria against any reference: E2–E5's reports mark their rows that
do not drive with it (`pipelines.experiments.driving`).
"""

from __future__ import annotations

import polars as pl

from models.registry import SHIELD_MAX, within_shield_limit  # the promotion gate's criterion too

LEARNED = ("crr", "bc", "bcq", "td3")
OFFLINE = ("crr", "bc", "bcq")
REFERENCE = "idm"
REACHED_MIN = 0.95
REACHED_MARGIN = 0.02
TRAVEL_TIME_RATIO = 1.25
OOD_MAX = 0.05
#: CRR against IDM: these may not be higher than IDM's.
CRR_NOT_WORSE = ("jerk_mean", "near_miss_2s")


def _check(name: str, value, limit, passed: bool) -> dict:
    return {"criterion": name, "value": value, "limit": limit, "passed": bool(passed)}


def _reached_enough(reached) -> bool:
    return reached is not None and reached >= REACHED_MIN


def _reached_as_many(reached, ref_reached) -> bool:
    return reached is not None and ref_reached is not None and reached >= ref_reached - REACHED_MARGIN - 1e-12


def _fast_enough(travel_time, ref_travel_time) -> bool:
    return travel_time is not None and ref_travel_time is not None \
        and travel_time <= TRAVEL_TIME_RATIO * ref_travel_time + 1e-9


def drives(row: dict, reference: dict) -> bool:
    """Whether the CAVs of `row` (a table row with `reached_line_share` and `travel_time_mean`)
    drive, against `reference` on the same demand (IDM in E1; the same policy without fault in
    E5; the reference variant in E3 and E4): the same criteria as `drive_checks`. Where this is
    false the row's safety metrics are those of vehicles that stall or creep, not a result."""
    reached = row.get("reached_line_share")
    return _reached_enough(reached) and _reached_as_many(reached, reference.get("reached_line_share")) \
        and _fast_enough(row.get("travel_time_mean"), reference.get("travel_time_mean"))


def drive_checks(e1: pl.DataFrame) -> dict[str, list[dict]]:
    """Method → its criteria ({criterion, value, limit, passed}); a missing value fails."""
    rows = {r["method"]: r for r in e1.iter_rows(named=True)}
    if REFERENCE not in rows:
        raise ValueError(f"E1 has no `{REFERENCE}` row to compare with; it has {sorted(rows)}")
    idm = rows[REFERENCE]
    out: dict[str, list[dict]] = {}
    for m in LEARNED:
        r = rows.get(m)
        if r is None:
            out[m] = [_check("evaluated in E1", None, "a row", False)]
            continue
        reached, tt = r.get("reached_line_share"), r.get("travel_time_mean")
        ref_reached, ref_tt = idm["reached_line_share"], idm["travel_time_mean"]
        checks = [
            _check("reached_line_share", reached, REACHED_MIN, _reached_enough(reached)),
            _check("reached_line_share vs IDM", reached, None if ref_reached is None else ref_reached - REACHED_MARGIN,
                   _reached_as_many(reached, ref_reached)),
            _check("zone travel time vs IDM", tt, None if ref_tt is None else TRAVEL_TIME_RATIO * ref_tt,
                   _fast_enough(tt, ref_tt)),
            _check("collisions", r.get("collisions"), 0, r.get("collisions") == 0),
        ]
        shield = r.get("shield_share")
        checks.append(_check("shield_share", shield, SHIELD_MAX, within_shield_limit(shield)))
        if m in OFFLINE:
            ood = r.get("ood_share")
            checks.append(_check("ood_share", ood, OOD_MAX, ood is not None and ood <= OOD_MAX))
        if m == "crr":
            for k in CRR_NOT_WORSE:
                mine, ref = r.get(k), idm.get(k)
                checks.append(_check(f"{k} vs IDM", mine, ref, mine is not None and ref is not None
                                     and mine <= ref + 1e-12))
        out[m] = checks
    return out


def passed(checks: dict[str, list[dict]]) -> bool:
    return all(c["passed"] for cs in checks.values() for c in cs)


def render(checks: dict[str, list[dict]]) -> str:
    """One line per method: PASS/FAIL and each criterion's value against its limit."""
    def num(x):
        return "–" if x is None else (f"{x:.3f}" if isinstance(x, float) else str(x))

    lines = []
    for m, cs in checks.items():
        verdict = "PASS" if all(c["passed"] for c in cs) else "FAIL"
        parts = [f"{c['criterion']} {num(c['value'])} ({'ok' if c['passed'] else 'limit ' + num(c['limit'])})"
                 for c in cs]
        lines.append(f"  {m:>4}: {verdict}  " + "; ".join(parts))
    return "\n".join(lines)
