"""The data's support and the control zone it defines (DESIGN.md "The control zone is the data's support").

A learned policy is only as good as the states its data covers. The drone sees the study approach
from the stop line back to the edge of its field of view (`Site.view_distance_m`, about 210 m at
the default site), so no transition lies further out; there a human drove, at speed. The control
zone is therefore the stretch of the approach from `start_m` before the stop line to the line:
before it SUMO's IDM drives a CAV like any vehicle (it departs at 0 m/s, as in the paper), from
there the controller drives it, and every method is measured over the same zone.

One definition, recorded end to end: the dataset's manifest holds the support it actually has
(each state feature's min/max on the training split, `support`) and the zone (`control_zone`);
the checkpoint and card carry both; evaluation, the gym environment, the gate and E1–E6 read them.
"""

from __future__ import annotations

import math

from pipelines import features as F
from pipelines.sites import Site

#: Decimals a support bound is rounded to (outwards), so that the recorded range holds every
#: training value exactly and reads well in a card.
_DECIMALS = 6


def feature_support(stats: dict[str, dict[str, float]], features=F.STATE_NAMES) -> dict[str, list[float]]:
    """{feature: [min, max]} from the dataset's training-split statistics (`dataset.normalisation_stats`)."""
    scale = 10 ** _DECIMALS
    return {f: [math.floor(stats[f]["min"] * scale) / scale, math.ceil(stats[f]["max"] * scale) / scale]
            for f in features}


def zone_start_m(site: Site, support: dict[str, list[float]] | None = None) -> float:
    """Where the controller takes over (m before the stop line): the site's field of view,
    tightened to the farthest distance the training data reaches when its support is known."""
    start = site.view_distance_m
    if support is not None and "d" in support:
        start = min(start, float(support["d"][1]))
    return start


def control_zone(site: Site, support: dict[str, list[float]] | None = None) -> dict[str, float | str]:
    """The zone as every manifest, card and run.json records it."""
    return {"start_m": zone_start_m(site, support), "end_m": 0.0, "site": site.name,
            "site_view_m": site.view_distance_m}
