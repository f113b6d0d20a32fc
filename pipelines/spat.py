"""Signal phase and timing of the study approach: the signal log repaired into a timeline, and the
SPaT state features read off it.

Real signal logs have gaps and inconsistent intervals. As in the paper (§3.2), the cycle is
extended with the average duration of each state: a gap is filled with the sequence of states
the cycle G → Y → R → G must have gone through between the states on either side, each at its
average duration, the number of whole cycles chosen so that the averages best fit the gap,
then scaled to fill it exactly. Overlapping intervals are trimmed (the later one wins); the
timeline is extended before and after the log, so that every sample has a time-to-green.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipelines.features import spat_features

CYCLE = ("G", "Y", "R")
_NEXT = {s: CYCLE[(i + 1) % 3] for i, s in enumerate(CYCLE)}
_PREV = {s: CYCLE[(i - 1) % 3] for i, s in enumerate(CYCLE)}


class SpatError(ValueError):
    pass


@dataclass(frozen=True)
class SpatTimeline:
    """Contiguous signal intervals [start, end) of one signal group, in seconds, and what was repaired."""

    starts: np.ndarray
    ends: np.ndarray
    states: np.ndarray
    average_s: dict[str, float]
    #: Seconds of the recording span that the log did not cover and the repair filled.
    repaired_s: float
    #: Seconds removed where intervals overlapped.
    overlap_s: float
    #: Gaps filled between logged intervals, and their total length (s), inside the span or not.
    gaps: int
    filled_s: float

    def at(self, t):
        """(t_cur, t_next, p_cur) at times t (s)."""
        t = np.asarray(t, dtype=float)
        if t.size and (t.min() < self.starts[0] or t.max() >= self.ends[-1]):
            raise SpatError(f"time {t.min()}..{t.max()} s is outside the signal timeline "
                            f"{self.starts[0]}..{self.ends[-1]} s")
        i = np.searchsorted(self.starts, t, side="right") - 1
        greens = self.starts[self.states == "G"]
        j = np.searchsorted(greens, t, side="right")
        next_green = greens[np.minimum(j, len(greens) - 1)]
        return spat_features(self.states[i], self.ends[i], next_green, t)


def _averages(iv: list[list], fallback_s: dict[str, float] | None) -> dict[str, float]:
    """Mean duration per state, from intervals whose both neighbours were logged back to back;
    a state the log never shows takes the site's nominal duration."""
    full: dict[str, list[float]] = {s: [] for s in CYCLE}
    seen: dict[str, list[float]] = {s: [] for s in CYCLE}
    for k, (state, start, end) in enumerate(iv):
        seen[state].append(end - start)
        inner = 0 < k < len(iv) - 1 and iv[k - 1][2] == start and iv[k + 1][1] == end
        if inner:
            full[state].append(end - start)
    out = {}
    for s in CYCLE:
        sample = full[s] or seen[s]
        if sample:
            out[s] = float(np.mean(sample))
        elif fallback_s and s in fallback_s:
            out[s] = float(fallback_s[s])
        else:
            raise SpatError(f"the signal log has no {s} interval and no nominal duration is known: "
                            "the cycle cannot be repaired")
    return out


def _fill(prev: list, nxt: list, avg: dict[str, float]) -> list[list]:
    """The intervals that fill the gap between prev and nxt, adjusting both ends; returns the new pieces."""
    gap = nxt[1] - prev[2]
    ext_prev = max(0.0, avg[prev[0]] - (prev[2] - prev[1]))
    ext_next = max(0.0, avg[nxt[0]] - (nxt[2] - nxt[1]))
    base = (CYCLE.index(nxt[0]) - CYCLE.index(prev[0]) - 1) % 3
    cycle_s = sum(avg.values())
    best = None
    for m in range(int(gap // cycle_s) + 2):
        states, s = [], prev[0]
        for _ in range(base + 3 * m):
            s = _NEXT[s]
            states.append(s)
        wanted = ext_prev + ext_next + sum(avg[x] for x in states)
        cost = abs(wanted - gap)
        if best is None or cost < best[0] - 1e-9:
            best = (cost, states, wanted)
    _, states, wanted = best
    if wanted <= 0:
        prev[2] = nxt[1]
        return []
    scale = gap / wanted
    prev[2] += ext_prev * scale
    pieces, t = [], prev[2]
    for s in states:
        pieces.append([s, t, t + avg[s] * scale])
        t += avg[s] * scale
    nxt[1] = t if not ext_next else nxt[1] - ext_next * scale
    if pieces:
        pieces[-1][2] = nxt[1]
    else:
        prev[2] = nxt[1]
    return pieces


def repair_timeline(states, start_s, end_s, span: tuple[float, float], horizon_s: float = 300.0,
                    fallback_s: dict[str, float] | None = None) -> SpatTimeline:
    """A gap-free timeline covering `span` (plus `horizon_s` after it) from one group's logged intervals.

    `fallback_s` (state -> seconds, the site's nominal program) stands in for a state that the
    log never shows, as in a short recording."""
    order = np.argsort(np.asarray(start_s, dtype=float), kind="stable")
    iv = [[str(states[k]), float(start_s[k]), float(end_s[k])] for k in order]
    if not iv:
        raise SpatError("the signal log has no interval for the study approach's signal group")
    t0, t1 = span
    logged = _covered(iv, t0, t1)
    # Overlaps: the later interval wins.
    overlap, clean = 0.0, []
    for cur in iv:
        while clean and cur[1] < clean[-1][2]:
            overlap += clean[-1][2] - cur[1]
            clean[-1][2] = cur[1]
            if clean[-1][2] <= clean[-1][1]:
                clean.pop()
        clean.append(cur)
    iv = _merge(clean)
    avg = _averages(iv, fallback_s)
    out, gaps, filled = [iv[0]], 0, 0.0
    for nxt in iv[1:]:
        prev = out[-1]
        if nxt[1] > prev[2] + 1e-9:
            gaps += 1
            filled += nxt[1] - prev[2]
            out.extend(_fill(prev, nxt, avg))
        out.append(nxt)
    out = _merge(out)
    # Before the log: the states that must have preceded it, at their average durations.
    first = out[0]
    if first[1] > t0:
        first[1] = min(first[1], max(t0, first[2] - avg[first[0]]))
        s, t = first[0], first[1]
        while t > t0:
            s = _PREV[s]
            out.insert(0, [s, t - avg[s], t])
            t -= avg[s]
    # After the log: the last interval runs its average duration, then whole cycles.
    last = out[-1]
    last[2] = max(last[2], last[1] + avg[last[0]])
    s, t = last[0], last[2]
    while t < t1 + horizon_s:
        s = _NEXT[s]
        out.append([s, t, t + avg[s]])
        t += avg[s]
    out = _merge(out)
    return SpatTimeline(
        starts=np.array([x[1] for x in out]), ends=np.array([x[2] for x in out]),
        states=np.array([x[0] for x in out]), average_s=avg,
        repaired_s=max(0.0, (t1 - t0) - logged), overlap_s=overlap, gaps=gaps, filled_s=filled,
    )


def _merge(iv: list[list]) -> list[list]:
    out: list[list] = []
    for cur in iv:
        if out and out[-1][0] == cur[0] and abs(out[-1][2] - cur[1]) < 1e-9:
            out[-1][2] = cur[2]
        else:
            out.append(list(cur))
    return out


def _covered(iv: list[list], t0: float, t1: float) -> float:
    """Seconds of [t0, t1] covered by at least one interval."""
    spans = sorted((max(a, t0), min(b, t1)) for _, a, b in iv if b > t0 and a < t1)
    total, cur_a, cur_b = 0.0, None, None
    for a, b in spans:
        if cur_b is None or a > cur_b:
            if cur_b is not None:
                total += cur_b - cur_a
            cur_a, cur_b = a, b
        else:
            cur_b = max(cur_b, b)
    if cur_b is not None:
        total += cur_b - cur_a
    return total
