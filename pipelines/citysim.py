"""The CitySim drop format (DESIGN.md "A drop"): file names, columns, units, signal states.

The one place that names the raw columns; the reader, the synthetic generator and the tests
import them from here.
"""

from __future__ import annotations

import re

TRAJECTORIES_FILE = "trajectories.csv"
SIGNAL_TIMING_FILE = "signal_timing.csv"
DROP_META_FILE = "drop.json"
#: A drop's files, in the order they are checked.
DROP_FILES = (DROP_META_FILE, SIGNAL_TIMING_FILE, TRAJECTORIES_FILE)

#: A drop id (= its folder's name): it names a lake folder (`drop=<id>`), a Dagster partition and a
#: run key, so it is kept to what every one of them takes literally: ASCII letters and digits, then
#: also `_`, `.` and `-`; no spaces, no glob or path characters.
DROP_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.\-]{0,127}$")
DROP_ID_RULE = ("a drop id (the folder's name) is 1 to 128 ASCII letters, digits, '_', '.' or '-', "
                "starting with a letter or digit")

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

# --- plausibility bounds: what no drone recording of a signalised intersection can hold. The
# reader refuses a value past them with the file, column, line and value (a unit mix-up, a
# tracker glitch, a corrupted file), so that the MDP and its normalisation only see physics.

#: Speed: 120 mph (53.6 m/s) is 2.7 times the default site's 45 mph limit and more than any car
#: reaches within a few hundred feet of a stop line; a higher value is a unit error or a glitch.
MAX_SPEED_MPH = 120.0
#: `heading` and `course` are angles: within one turn either way.
MAX_ABS_ANGLE_DEG = 360.0
#: Positions (the `ft` columns) lie in the site's image frame, `0 <= x <= width`, `0 <= y <= height`
#: (`pipelines.sites.CitySimFrame`), give or take this margin: a long vehicle's box corners may
#: reach past the edge of the image while its centre is tracked.
FRAME_MARGIN_FT = 100.0
#: Frame rates: video is recorded at a few to a few hundred frames per second.
MAX_FPS = 1000.0
#: A recording (and every frame number of a drop, trajectories and signal log) spans at most a day.
MAX_RECORDING_S = 24 * 3600.0

SIGNAL_TIMING_COLUMNS = ("signal_group", "state", "start_frame", "end_frame")
#: Accepted spellings of a signal state (case-insensitive) and the state they mean.
SIGNAL_STATES = {"g": "G", "green": "G", "y": "Y", "yellow": "Y", "amber": "Y", "r": "R", "red": "R"}

#: Lake column -> CitySim column it comes from, so that an error found after conversion names
#: the column the user has in the file.
LAKE_TO_CSV = {
    "frame": "frameNum",
    "t_s": "frameNum",
    "car_id": "carId",
    "lane_id": "laneId",
    "speed_mps": "speed",
    "heading_deg": "heading",
    "course_deg": "course",
    **{f"{lp}_{axis.lower()}_m": f"{p}{axis}ft" for lp, p in zip(LAKE_POINTS, POINTS) for axis in ("X", "Y")},
}
