"""Which rows of an experiment's table do not drive, and how its report says so.

A vehicle that stands still has no conflict and no jerk: where a fault (E5) or a retrained variant
(E3, E4) stalls its CAVs or makes them creep, or a market penetration rate (E2) stalls the traffic,
its TTC and jerk look better than the reference's. The report marks those rows, in the table (and
in the figure, E3–E5), and says what shows it, with the criteria `ilsg drive-check` holds E1's
policies to (`pipelines.driving_criteria.drives`), measured against the experiment's own
reference on the same demand: MPR 0 of the same volume (E2), the full model (E3), the cell (1, 1)
(E4), the same policy without fault (E5).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import polars as pl

from pipelines.driving_criteria import SHIELD_MAX, drives, within_shield_limit
from pipelines.reports.tables import fmt

MARK = "**does not drive**"


def marked(name: str, stalled: bool) -> str:
    """A table cell's name, with the mark where its row does not drive."""
    return f"{name} ({MARK})" if stalled else name


def _references(table: pl.DataFrame, key: str, reference, by: Sequence[str]) -> dict[tuple, dict]:
    """The reference row of each group `by`."""
    return {tuple(r[b] for b in by): r for r in table.filter(pl.col(key) == reference).iter_rows(named=True)}


def _row_name(table: pl.DataFrame, r: dict, key: str, by: Sequence[str], what: str,
              labels: Mapping[object, str] | None) -> str:
    """A row as a paragraph names it: `what`, its label as the table shows it, then its `by` values
    where the table has several."""
    who = "".join(f" ({r[b]})" for b in by if table[b].n_unique() > 1)
    return f"{what}{(labels or {}).get(r[key], f'`{r[key]}`')}{who}"


def not_driving(table: pl.DataFrame, key: str, reference, by: Sequence[str] = ()) -> set[tuple]:
    """(*by, key) of the rows that do not drive against the row of the same `by` whose `key` is
    `reference` (the reference row against itself: its CAVs must reach the line too); rows without
    a reference row are not judged."""
    refs = _references(table, key, reference, by)
    out = set()
    for r in table.iter_rows(named=True):
        ref = refs.get(tuple(r[b] for b in by))
        if ref is not None and not drives(r, ref):
            out.add((*[r[b] for b in by], r[key]))
    return out


def reach_note(r: dict) -> str:
    """The short note a figure puts on a row that does not drive."""
    return f"does not drive:\n{fmt(r.get('reached_line_share'), 1, True)} reach the line"


def not_driving_text(table: pl.DataFrame, key: str, reference, stalled: set[tuple], by: Sequence[str] = (),
                     what: str = "", reference_label: str | None = None, against: str | None = None,
                     labels: Mapping[object, str] | None = None, vehicles: str = "CAVs") -> str:
    """One paragraph naming each row that does not drive (`what` before its name, `labels` its
    name as the table shows it), with its reached share, zone travel time and out-of-support share
    beside its reference's (`reference_label` after those; `against` names the reference in the
    closing sentence); `vehicles`: whose shares they are. Empty when every row drives."""
    if not stalled:
        return ""
    refs = _references(table, key, reference, by)
    rows = [r for r in table.iter_rows(named=True) if (*[r[b] for b in by], r[key]) in stalled]
    ref_label = reference_label or f"`{reference}`"
    said = []
    for r in rows:
        ref = refs[tuple(r[b] for b in by)]
        support = "" if r.get("ood_share") is None else (
            f", and {fmt(r['ood_share'], 3, True)} of the decisions are outside the training data's support "
            f"({ref_label}: {fmt(ref.get('ood_share'), 3, True)})")
        said.append(f"{_row_name(table, r, key, by, what, labels)}: "
                    f"{fmt(r.get('reached_line_share'), 3, True)} of the {vehicles} reach the line "
                    f"({ref_label}: {fmt(ref.get('reached_line_share'), 3, True)}), they spend "
                    f"{fmt(r.get('travel_time_mean'), 1)} s in the zone ({ref_label}: {fmt(ref.get('travel_time_mean'), 1)} s)"
                    + support)
    text = "; ".join(said)
    lost = "" if not any(r[key] == reference for r in rows) else (
        f" The reference itself ({ref_label}) does not drive here, so the rows are compared with a stall: "
        "their differences say little.")
    return ("**Not every row drives.** " + text[:1].upper() + text[1:] + "." + lost
            + " Their TTC, jerk and headway are those of vehicles that stand still or creep — a vehicle that does "
            "not move has no conflict and no jerk — so they are a "
            f"failure, not an improvement: the table marks them {MARK}. The criteria are `ilsg drive-check`'s "
            f"(`pipelines.driving_criteria.drives`), against {against or ref_label} on the same demand.")


def law_driven_text(table: pl.DataFrame, key: str, reference, stalled: set[tuple], by: Sequence[str] = (),
                    what: str = "", reference_label: str | None = None,
                    labels: Mapping[object, str] | None = None) -> str:
    """One paragraph naming each row that drives but whose decisions the safety law cut more often
    than a policy judged on its own may need (`driving_criteria.SHIELD_MAX`), with its reference's
    share beside it: there the TTC and headway are partly the law's, not the policy's. Rows that do
    not drive (`stalled`) are left to `not_driving_text`. Empty when there is none."""
    refs = _references(table, key, reference, by)
    ref_label = reference_label or f"`{reference}`"
    said = []
    for r in table.iter_rows(named=True):
        group = tuple(r[b] for b in by)
        share = r.get("shield_share")
        if (*group, r[key]) in stalled or share is None or within_shield_limit(share):
            continue
        ref = refs.get(group) or {}
        said.append(f"{_row_name(table, r, key, by, what, labels)}: {fmt(share, 3, True)} "
                    f"({ref_label}: {fmt(ref.get('shield_share'), 3, True)})")
    if not said:
        return ""
    text = "; ".join(said)
    return ("**The safety law drove some rows.** The law v = min(a, a_IDM) cut the policy's command in more "
            f"than {fmt(SHIELD_MAX, 0, True)} of the decisions, the most a policy may need and still count as "
            "driving on its own (`pipelines.driving_criteria.SHIELD_MAX`, as `ilsg drive-check` holds E1's "
            f"policies to): {text}. Their TTC and headway are partly the law's, not the "
            "policy's.")
