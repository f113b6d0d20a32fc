"""Traffic demand on a site: Poisson arrivals per approach, split over the site's movements and lanes.

Shared by the synthetic drops (human drivers only) and the evaluation scenario (CAVs among them).
"""

from __future__ import annotations

import numpy as np

from pipelines.sites import Site


def approach_lanes(site: Site, approach: str, turn: str | None = None) -> list[int]:
    """SUMO lane indices of an approach edge (serving `turn` if given), from the site's lane map."""
    out = []
    for lane in site.lanes:
        edge, _, index = lane.sumo_lane.rpartition("_")
        if edge == approach and (turn is None or lane.movement == turn):
            out.append(int(index))
    return sorted(out)


def poisson_arrivals(site: Site, veh_per_h: dict[str, float], horizon_s: float, rng: np.random.Generator):
    """Arrivals over [0, horizon_s): arrays (depart_s, movement index, lane index), ordered by time.

    Each approach is a Poisson process at its rate; a vehicle's movement follows the site's turn
    shares and its lane is drawn uniformly among the lanes serving that movement."""
    departs, moves, lanes = [], [], []
    for approach in site.approach_edges:
        n = rng.poisson(veh_per_h[approach] / 3600.0 * horizon_s)
        t = np.sort(rng.uniform(0.0, horizon_s, n))
        idx = [i for i, m in enumerate(site.movements) if m.approach == approach]
        shares = np.array([site.movements[i].share for i in idx])
        chosen = rng.choice(idx, size=n, p=shares / shares.sum())
        by_turn = {m.turn: approach_lanes(site, approach, m.turn) for m in site.movements if m.approach == approach}
        for ti, mi in zip(t, chosen):
            options = by_turn[site.movements[mi].turn]
            departs.append(ti)
            moves.append(int(mi))
            lanes.append(options[int(rng.integers(0, len(options)))] if len(options) > 1 else options[0])
    order = np.lexsort((np.array(moves, dtype=int), np.array(departs, dtype=float)))
    return np.array(departs, dtype=float)[order], np.array(moves, dtype=int)[order], np.array(lanes, dtype=int)[order]
