"""Sites: what both SUMO and the CitySim coordinate frame need to know about one intersection.

Each site is one module in this package (the default is `university_alafaya`); its SUMO
network sources are plain XML under `sites/sumo/<name>/`.
"""

from __future__ import annotations

import importlib
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

FT_PER_M = 1.0 / 0.3048
M_PER_FT = 0.3048
#: Metres per degree of latitude (WGS-84 mean); adequate over a few hundred metres.
M_PER_DEG_LAT = 111_320.0

SITE_NAMES = ("university_alafaya",)
DEFAULT_SITE = SITE_NAMES[0]
NETWORK_SOURCES = Path(__file__).parent / "sumo"


@dataclass(frozen=True)
class CitySimFrame:
    """The drone image frame: x to the right, y *down* the image, in pixels and in feet.

    SUMO works in metres with x east and y north. Pixel (0, 0) is the image's top-left
    corner, which sits at `origin_m` in SUMO coordinates; the image is north-up.
    """

    origin_m: tuple[float, float]
    ft_per_px: float
    width_px: int
    height_px: int
    #: Latitude and longitude of the SUMO origin (the intersection centre).
    geo_ref: tuple[float, float]

    def sumo_to_ft(self, x_m, y_m):
        x_m, y_m = np.asarray(x_m, dtype=float), np.asarray(y_m, dtype=float)
        return (x_m - self.origin_m[0]) * FT_PER_M, (self.origin_m[1] - y_m) * FT_PER_M

    def ft_to_sumo(self, x_ft, y_ft):
        x_ft, y_ft = np.asarray(x_ft, dtype=float), np.asarray(y_ft, dtype=float)
        return self.origin_m[0] + x_ft * M_PER_FT, self.origin_m[1] - y_ft * M_PER_FT

    def ft_to_px(self, v_ft):
        return np.asarray(v_ft, dtype=float) / self.ft_per_px

    def sumo_to_latlon(self, x_m, y_m):
        lat0, lon0 = self.geo_ref
        x_m, y_m = np.asarray(x_m, dtype=float), np.asarray(y_m, dtype=float)
        lat = lat0 + y_m / M_PER_DEG_LAT
        lon = lon0 + x_m / (M_PER_DEG_LAT * math.cos(math.radians(lat0)))
        return lat, lon

    def sumo_direction_to_frame(self, dx: float, dy: float) -> tuple[float, float]:
        return (dx, -dy)

    @staticmethod
    def heading_to_course(heading_deg):
        """Heading (degrees clockwise from north) to course (atan2(dy, dx) in the y-down frame), in [-180, 180)."""
        c = np.asarray(heading_deg, dtype=float) - 90.0
        return (c + 180.0) % 360.0 - 180.0

    def contains(self, x_m, y_m):
        """True where a SUMO point is inside the drone's field of view."""
        x_ft, y_ft = self.sumo_to_ft(x_m, y_m)
        x_px, y_px = self.ft_to_px(x_ft), self.ft_to_px(y_ft)
        return (x_px >= 0) & (x_px < self.width_px) & (y_px >= 0) & (y_px < self.height_px)


@dataclass(frozen=True)
class SignalGroup:
    """One signal group: the traffic-light link indices that always show the same state."""

    name: str
    description: str
    link_indices: tuple[int, ...]


@dataclass(frozen=True)
class ApproachLane:
    """A SUMO lane and the CitySim `laneId` the drone lane map gives it."""

    sumo_lane: str
    citysim_lane_id: int
    movement: str  # "right", "through", "left" on an approach; "exit" on a departure edge


@dataclass(frozen=True)
class Movement:
    """An origin-destination movement with its share of the approach's demand."""

    approach: str  # approach edge, e.g. "N2C"
    exit: str  # departure edge, e.g. "C2S"
    turn: str  # "right", "through", "left"
    share: float


@dataclass(frozen=True)
class Site:
    """One intersection: its SUMO network sources, its CitySim frame and its study approach."""

    name: str
    title: str
    tls_id: str
    speed_limit_mps: float
    cycle_s: float
    frame: CitySimFrame
    lanes: tuple[ApproachLane, ...]
    signal_groups: tuple[SignalGroup, ...]
    study_edge: str
    study_signal_group: str
    #: Stop line of the study approach, SUMO metres: the end of its lanes.
    study_stop_line_m: tuple[tuple[float, float], tuple[float, float]]
    #: Direction of travel on the study approach, SUMO metres (unit vector).
    study_direction_m: tuple[float, float]
    #: Hourly demand per approach edge (all lanes), the basis of synthetic drops.
    demand_veh_per_h: dict[str, float]
    movements: tuple[Movement, ...]
    #: Approach edges (SUMO ids), one per leg.
    approach_edges: tuple[str, ...] = field(default=())
    #: The fixed-time program's G/Y/R durations (s) per signal group; repairs of a signal log
    #: fall back on them for a state the log never shows.
    nominal_durations_s: dict[str, dict[str, float]] = field(default_factory=dict)

    @property
    def network_dir(self) -> Path:
        return NETWORK_SOURCES / self.name

    @property
    def lane_map(self) -> dict[str, int]:
        return {lane.sumo_lane: lane.citysim_lane_id for lane in self.lanes}

    @property
    def study_lane_ids(self) -> list[int]:
        """CitySim laneIds of the study lanes: the study approach's lanes governed by its signal group."""
        return [
            lane.citysim_lane_id
            for lane in self.lanes
            if lane.sumo_lane.startswith(self.study_edge + "_") and lane.movement == "through"
        ]

    def group(self, name: str) -> SignalGroup:
        for g in self.signal_groups:
            if g.name == name:
                return g
        raise KeyError(f"site {self.name!r} has no signal group {name!r}; it has {[g.name for g in self.signal_groups]}")

    @property
    def study_stop_line_ft(self) -> list[list[float]]:
        pts = []
        for x, y in self.study_stop_line_m:
            xf, yf = self.frame.sumo_to_ft(x, y)
            pts.append([round(float(xf), 4), round(float(yf), 4)])
        return pts

    @property
    def view_distance_m(self) -> float:
        """How far before the stop line the drone sees the study approach (m): from the stop line's
        midpoint back against the travel direction to the edge of the field of view. The MDP
        dataset cannot reach further, so a learned policy cannot be in its support beyond it."""
        (x1, y1), (x2, y2) = self.study_stop_line_m
        px, py = (x1 + x2) / 2.0, (y1 + y2) / 2.0
        ux, uy = self.study_direction_m
        f = self.frame
        x_lo, y_hi = f.origin_m
        x_hi = x_lo + f.width_px * f.ft_per_px * M_PER_FT
        y_lo = y_hi - f.height_px * f.ft_per_px * M_PER_FT
        # Walking upstream, p − s·u leaves the rectangle at the smallest s that crosses an edge.
        limits = []
        for p, u, lo, hi in ((px, ux, x_lo, x_hi), (py, uy, y_lo, y_hi)):
            if abs(u) > 1e-12:
                limits.append(max((p - lo) / u, (p - hi) / u))
        return float(min(limits))

    @property
    def study_direction_frame(self) -> list[float]:
        dx, dy = self.frame.sumo_direction_to_frame(*self.study_direction_m)
        return [float(dx), float(dy)]

    def default_study_approach(self) -> dict:
        """The `study_approach` object of drop.json that applies when a drop omits it."""
        return {
            "signal_group": self.study_signal_group,
            "lanes": self.study_lane_ids,
            "stop_line_ft": self.study_stop_line_ft,
            "travel_direction": self.study_direction_frame,
        }


def get_site(name: str | None = None) -> Site:
    """The site of that name (default University Blvd @ Alafaya Trail)."""
    chosen = name or DEFAULT_SITE
    if chosen not in SITE_NAMES:
        raise ValueError(f"unknown site {chosen!r}; known sites: {', '.join(SITE_NAMES)}")
    module = importlib.import_module(f"{__name__}.{chosen}")
    return module.SITE
