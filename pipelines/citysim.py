"""The CitySim drop format (DESIGN.md "A drop"): file names, columns, units, signal states.

The one place that names the raw columns; the reader, the synthetic generator and the tests
import them from here.
"""

from __future__ import annotations

TRAJECTORIES_FILE = "trajectories.csv"
SIGNAL_TIMING_FILE = "signal_timing.csv"
DROP_META_FILE = "drop.json"

#: Geometric points of a vehicle, in CitySim's naming. Bounding-box vertex 1 is front right,
#: 2 rear right, 3 rear left, 4 front left.
POINTS = ("carCenter", "head", "tail", "boundingBox1", "boundingBox2", "boundingBox3", "boundingBox4")
#: The same points in the lake's naming (metres, CitySim frame).
LAKE_POINTS = ("center", "head", "tail", "bbox1", "bbox2", "bbox3", "bbox4")

PIXEL_COLUMNS = tuple(f"{p}{axis}" for p in POINTS for axis in ("X", "Y"))
FEET_COLUMNS = tuple(f"{p}{axis}ft" for p in POINTS for axis in ("X", "Y"))
GEO_COLUMNS = tuple(f"{p}{axis}" for p in POINTS for axis in ("Lat", "Lon"))

INT_COLUMNS = ("frameNum", "carId", "laneId")
MOTION_COLUMNS = ("speed", "heading", "course")
REQUIRED_COLUMNS = ("frameNum", "carId", *PIXEL_COLUMNS, *FEET_COLUMNS, *MOTION_COLUMNS, "laneId")
OPTIONAL_COLUMNS = GEO_COLUMNS
#: Column order of a written drop (what `ilsg synth` writes).
ALL_COLUMNS = ("frameNum", "carId", *PIXEL_COLUMNS, *FEET_COLUMNS, *GEO_COLUMNS, *MOTION_COLUMNS, "laneId")

FT_TO_M = 0.3048
MPH_TO_MPS = 0.44704

SIGNAL_TIMING_COLUMNS = ("signal_group", "state", "start_frame", "end_frame")
#: Accepted spellings of a signal state (case-insensitive) and the state they mean.
SIGNAL_STATES = {"g": "G", "green": "G", "y": "Y", "yellow": "Y", "amber": "Y", "r": "R", "red": "R"}

#: Lake column -> CitySim column it comes from, so that an error found after conversion names
#: the column the user has in the file.
LAKE_TO_CSV = {
    "frame": "frameNum",
    "car_id": "carId",
    "lane_id": "laneId",
    "speed_mps": "speed",
    "heading_deg": "heading",
    "course_deg": "course",
    **{f"{lp}_{axis.lower()}_m": f"{p}{axis}ft" for lp, p in zip(LAKE_POINTS, POINTS) for axis in ("X", "Y")},
}
