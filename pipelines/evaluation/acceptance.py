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
do not drive with it (`pipelines.experiments.driving`). The driving criteria (the first four) are
`pipelines.driving_criteria`'s, which the promotion gate holds a candidate to as well.
"""

from __future__ import annotations

import polars as pl

# The driving criteria, the promotion gate's too (one definition: `pipelines.driving_criteria`).
from pipelines.driving_criteria import (REACHED_MARGIN, REACHED_MIN, SHIELD_MAX, TRAVEL_TIME_RATIO,  # noqa: F401
                                        drives, fast_enough, reached_as_many, reached_enough,
                                        within_shield_limit)

LEARNED = ("crr", "bc", "bcq", "td3")
OFFLINE = ("crr", "bc", "bcq")
REFERENCE = "idm"
OOD_MAX = 0.05
#: CRR against IDM: these may not be higher than IDM's.
CRR_NOT_WORSE = ("jerk_mean", "near_miss_2s")


def _check(name: str, value, limit, passed: bool) -> dict:
    return {"criterion": name, "value": value, "limit": limit, "passed": bool(passed)}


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
            _check("reached_line_share", reached, REACHED_MIN, reached_enough(reached)),
            _check("reached_line_share vs IDM", reached, None if ref_reached is None else ref_reached - REACHED_MARGIN,
                   reached_as_many(reached, ref_reached)),
            _check("zone travel time vs IDM", tt, None if ref_tt is None else TRAVEL_TIME_RATIO * ref_tt,
                   fast_enough(tt, ref_tt)),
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
