"""A drop built by hand, where every MDP value is known by arithmetic.

Frame coordinates in metres, y down the image; the study approach travels +y and its stop
line is y = 100 m, so d = 100 − y_head. 30 frames per second; grid every 15th frame.

Signal SBT: G [0, 10) s, Y [10, 14), R [14, 40), G [40, 60), Y [60, 64), R [64, 90).

Cars:
1 leader, lane 2, t 0–2.5: y_head = 40 + 10 t, v = 10, length 5
2 ego,    lane 2, t 0–2.5: y_head = 29 + 12 t, v = 12 (gap 6 − 2t, closing 2 m/s)
3 stops at red, lane 3, t 14–22: v = 12 − 3τ until τ = 4, then 0; stops 1 m before the line
4 ego,    lane 2, t 40–44: y_head = 20 + 10τ, v = 10
5 leader of 4 in lane 2 until τ = 2, then in lane 3: y_head = 50 + 10τ
6 crosses the stop line, lane 4, t 44–48: y_head = 70 + 10τ (d = 30 − 10τ), lane 0 after the line
7 never on a study lane (lane 12)
8 on lane 2 but northbound
9 lane 4, t 44–45, y_head = 85 + 10τ: a 10 m fragment (dropped), still the leader of 6
10 frames 3–10 only: no grid sample
11 crossing traffic inside the intersection box (laneId 0) at t 47–48, nearer than 6's s′: no leader
"""

from __future__ import annotations

import numpy as np
import polars as pl

from pipelines.citysim import FT_TO_M
from pipelines.drops.ingest import DropMeta
from pipelines.schemas import RawTrajectories, SignalTiming

FPS = 30
STOP_Y = 100.0
LANE_X = {2: 10.0, 3: 13.2, 4: 16.4, 12: 30.0, 0: 16.4}
DROP = "hand"

META = DropMeta(
    drop_id=DROP, site="university_alafaya", fps=float(FPS),
    study_approach={"signal_group": "SBT", "lanes": [2, 3, 4],
                    "stop_line_ft": [[0.0, STOP_Y / FT_TO_M], [20.0 / FT_TO_M, STOP_Y / FT_TO_M]],
                    "travel_direction": [0.0, 1.0]},
    study_approach_is_default=False,
)

SIGNAL_S = [("G", 0, 10), ("Y", 10, 14), ("R", 14, 40), ("G", 40, 60), ("Y", 60, 64), ("R", 64, 90)]


def signal_table(intervals=SIGNAL_S) -> pl.DataFrame:
    rows = [("SBT", s, int(a * FPS), int(b * FPS) - 1) for s, a, b in intervals]
    rows += [("NBT", "G", 0, 90 * FPS - 1)]  # another group, ignored by the study approach
    df = pl.DataFrame(rows, schema={"signal_group": pl.String, "state": pl.String,
                                    "start_frame": pl.Int64, "end_frame": pl.Int64}, orient="row")
    df = df.select(pl.lit(DROP).alias("drop_id"), "signal_group", "state", "start_frame", "end_frame",
                   (pl.col("start_frame") / FPS).alias("start_s"), ((pl.col("end_frame") + 1) / FPS).alias("end_s"))
    return SignalTiming.validate(df.sort("signal_group", "start_frame"))


def _car(car_id, t0, t1, y_head, v, lane, length=5.0, width=2.0, northbound=False, frames=None):
    f = np.arange(int(round(t0 * FPS)), int(round(t1 * FPS)) + 1) if frames is None else np.asarray(frames)
    t = f / FPS
    tau = t - t0
    yh = np.asarray(y_head(tau), dtype=float) * np.ones_like(tau)
    sp = np.asarray(v(tau), dtype=float) * np.ones_like(tau)
    ln = np.asarray(lane(tau)) * np.ones_like(tau, dtype=np.int64)
    x = np.array([LANE_X[int(k)] for k in ln])
    sign = -1.0 if northbound else 1.0  # direction of travel along y
    yc = yh - sign * length / 2
    yt = yh - sign * length
    hw = width / 2
    # vertices: 1 front right, 2 rear right, 3 rear left, 4 front left (right of a +y traveller is −x)
    right = -hw * sign
    cols = {
        "drop_id": [DROP] * len(f), "frame": f, "car_id": np.full(len(f), car_id), "t_s": t,
        "center_x_m": x, "center_y_m": yc, "head_x_m": x, "head_y_m": yh, "tail_x_m": x, "tail_y_m": yt,
        "bbox1_x_m": x + right, "bbox1_y_m": yh, "bbox2_x_m": x + right, "bbox2_y_m": yt,
        "bbox3_x_m": x - right, "bbox3_y_m": yt, "bbox4_x_m": x - right, "bbox4_y_m": yh,
        "speed_mps": sp, "heading_deg": np.full(len(f), 0.0 if northbound else 180.0),
        "course_deg": np.full(len(f), -90.0 if northbound else 90.0), "lane_id": ln,
    }
    return pl.DataFrame(cols)


def _stop_y(tau):
    tau = np.minimum(tau, 4.0)
    return 75.0 + 12.0 * tau - 1.5 * tau**2


def raw_table() -> pl.DataFrame:
    cars = [
        _car(1, 0, 2.5, lambda s: 40 + 10 * s, lambda s: 10.0, lambda s: 2),
        _car(2, 0, 2.5, lambda s: 29 + 12 * s, lambda s: 12.0, lambda s: 2),
        _car(3, 14, 22, _stop_y, lambda s: np.maximum(12 - 3 * s, 0.0), lambda s: 3),
        _car(4, 40, 44, lambda s: 20 + 10 * s, lambda s: 10.0, lambda s: 2),
        _car(5, 40, 44, lambda s: 50 + 10 * s, lambda s: 10.0, lambda s: np.where(s < 2, 2, 3)),
        _car(6, 44, 48, lambda s: 70 + 10 * s, lambda s: 10.0, lambda s: np.where(30 - 10 * s > 0, 4, 0)),
        _car(7, 0, 3, lambda s: 10 + 10 * s, lambda s: 10.0, lambda s: 12),
        _car(8, 20, 25, lambda s: 90 - 10 * s, lambda s: 10.0, lambda s: 2, northbound=True),
        _car(9, 44, 45, lambda s: 85 + 10 * s, lambda s: 10.0, lambda s: 4),
        _car(10, 0, 0, lambda s: 30 + 10 * s, lambda s: 10.0, lambda s: 3, frames=range(3, 11)),
        _car(11, 47, 48, lambda s: 103 + 0 * s, lambda s: 8.0, lambda s: 0),
    ]
    return RawTrajectories.validate(pl.concat(cars).sort("car_id", "frame"))
