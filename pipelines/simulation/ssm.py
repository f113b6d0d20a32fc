"""Reading SUMO's SSM device log, the reference our TTC is checked against."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import polars as pl

#: SSM encounter type 2, FOLLOWING_FOLLOWER: ego is the follower, the foe its leader
#: (3, FOLLOWING_LEADER, is the same encounter seen from the leader).
FOLLOWING_FOLLOWER = 2


def following_ttc(path: Path) -> pl.DataFrame:
    """(ego, foe, t_s, ttc_ssm) for every logged step where ego follows foe and SSM gives a TTC."""
    rows = []
    for conflict in ET.parse(path).getroot().iter("conflict"):
        ego, foe = conflict.get("ego"), conflict.get("foe")
        times = conflict.find("timeSpan").get("values").split()
        types = conflict.find("typeSpan").get("values").split()
        ttcs = conflict.find("TTCSpan").get("values").split()
        for t, kind, ttc in zip(times, types, ttcs):
            if int(kind) == FOLLOWING_FOLLOWER and ttc != "NA":
                rows.append((ego, foe, float(t), float(ttc)))
    return pl.DataFrame(rows, schema={"ego": pl.String, "foe": pl.String, "t_s": pl.Float64, "ttc_ssm": pl.Float64},
                        orient="row")
