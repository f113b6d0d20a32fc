"""Synthetic drops: the contract's format, physically consistent, deterministic per seed."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import polars as pl
import pytest

from pipelines import citysim
from pipelines.drops.ingest import read_drop
from pipelines.drops.synth import synthesize_drop
from tests.conftest import SMALL

FILES = (citysim.TRAJECTORIES_FILE, citysim.SIGNAL_TIMING_FILE, citysim.DROP_META_FILE)


@pytest.fixture(scope="module")
def table(small_drop) -> pl.DataFrame:
    return pl.read_csv(small_drop / citysim.TRAJECTORIES_FILE)


def test_same_seed_gives_a_byte_identical_drop_and_another_seed_does_not(small_drop, session_root, tmp_path):
    again = synthesize_drop(tmp_path / "small", SMALL, session_root).drop_dir
    for name in FILES:
        assert (again / name).read_bytes() == (small_drop / name).read_bytes(), name
    other = synthesize_drop(tmp_path / "other" / "small", dataclasses.replace(SMALL, seed=SMALL.seed + 1),
                            session_root).drop_dir
    assert (other / citysim.TRAJECTORIES_FILE).read_bytes() != (small_drop / citysim.TRAJECTORIES_FILE).read_bytes()


def test_files_follow_the_contract(small_drop, table, site):
    assert tuple(table.columns) == citysim.ALL_COLUMNS
    assert table.schema["frameNum"] == pl.Int64 and table.schema["carId"] == pl.Int64
    assert table.schema["laneId"] == pl.Int64
    meta = json.loads((small_drop / citysim.DROP_META_FILE).read_text())
    assert meta["drop_id"] == "small" and meta["site"] == site.name and meta["fps"] == 30
    assert meta["study_approach"] == site.default_study_approach()
    signal = pl.read_csv(small_drop / citysim.SIGNAL_TIMING_FILE)
    assert tuple(signal.columns) == citysim.SIGNAL_TIMING_COLUMNS
    assert set(signal["state"]) <= {"G", "Y", "R"}
    assert set(signal["signal_group"]) == {g.name for g in site.signal_groups}
    # The reader accepts it.
    drop = read_drop(small_drop)
    assert drop.trajectories.height == table.height
    # 30 fps over one minute, every frame present.
    assert table["frameNum"].min() == 0 and table["frameNum"].max() == 30 * 60 - 1


def test_units_and_frames_agree(table, site):
    fr = site.frame
    for p in citysim.POINTS:
        for axis in ("X", "Y"):
            np.testing.assert_allclose(table[f"{p}{axis}"], table[f"{p}{axis}ft"] / fr.ft_per_px, atol=0.01)
    x_m, y_m = fr.ft_to_sumo(table["carCenterXft"].to_numpy(), table["carCenterYft"].to_numpy())
    lat, lon = fr.sumo_to_latlon(x_m, y_m)
    np.testing.assert_allclose(table["carCenterLat"], lat, atol=1e-7)
    np.testing.assert_allclose(table["carCenterLon"], lon, atol=1e-7)
    assert fr.contains(x_m, y_m).all()  # only vehicles in the field of view are recorded
    heading = table["heading"].to_numpy()
    np.testing.assert_allclose(table["course"], fr.heading_to_course(heading), atol=0.02)


def test_bounding_boxes_are_rectangles_around_the_centre(table):
    pt = {p: np.stack([table[f"{p}Xft"].to_numpy(), table[f"{p}Yft"].to_numpy()], axis=1) for p in citysim.POINTS}
    b1, b2, b3, b4 = (pt[f"boundingBox{i}"] for i in range(1, 5))
    right_side, front = b1 - b2, b4 - b1
    length = np.linalg.norm(right_side, axis=1)
    width = np.linalg.norm(front, axis=1)
    np.testing.assert_allclose(np.linalg.norm(b4 - b3, axis=1), length, atol=0.01)  # left side
    np.testing.assert_allclose(np.linalg.norm(b3 - b2, axis=1), width, atol=0.01)  # rear
    cos = (right_side * front).sum(axis=1) / (length * width)
    assert np.abs(cos).max() < 1e-3  # right angles
    np.testing.assert_allclose((b1 + b2 + b3 + b4) / 4, pt["carCenter"], atol=0.01)
    np.testing.assert_allclose((pt["head"] + pt["tail"]) / 2, pt["carCenter"], atol=0.01)
    np.testing.assert_allclose((b1 + b4) / 2, pt["head"], atol=0.01)
    assert (length * citysim.FT_TO_M > 3.0).all() and (width * citysim.FT_TO_M > 1.4).all()
    assert (width < length).all()


def _per_second(table: pl.DataFrame):
    """Displacement over 1 s (30 frames) of each car, with its speed and course at the start."""
    t = table.sort("carId", "frameNum").with_columns(
        pl.col("carCenterXft").shift(-30).over("carId").alias("x1"),
        pl.col("carCenterYft").shift(-30).over("carId").alias("y1"),
        pl.col("frameNum").shift(-30).over("carId").alias("f1"),
        pl.col("speed").rolling_mean(31).shift(-30).over("carId").alias("v_mean"),
        pl.col("course").shift(-15).over("carId").alias("course_mid"),
    ).filter(pl.col("f1") == pl.col("frameNum") + 30)
    dx = (t["x1"] - t["carCenterXft"]).to_numpy() * citysim.FT_TO_M
    dy = (t["y1"] - t["carCenterYft"]).to_numpy() * citysim.FT_TO_M
    return t, dx, dy


def test_speed_course_and_motion_agree(table, site):
    t, dx, dy = _per_second(table)
    v = t["v_mean"].to_numpy() * citysim.MPH_TO_MPS
    straight = t["laneId"].is_in([lane.citysim_lane_id for lane in site.lanes]).to_numpy()
    # On straight lanes the distance moved in a second is the mean speed, within the tracker jitter.
    err = np.abs(np.hypot(dx, dy) - v)[straight]
    assert np.median(err) < 0.1 and np.quantile(err, 0.99) < 0.5
    # The course points where the vehicle moves: a second's chord is parallel to the course
    # half-way along it (exactly so on a circular arc).
    moving = np.hypot(dx, dy) > 3.0
    motion = np.degrees(np.arctan2(dy, dx))[moving]
    diff = (motion - t["course_mid"].to_numpy()[moving] + 180) % 360 - 180
    assert np.median(np.abs(diff)) < 1.0 and np.quantile(np.abs(diff), 0.95) < 5.0
    # Speeds are plausible for a 14 m/s road with heterogeneous drivers.
    speed = table["speed"].to_numpy() * citysim.MPH_TO_MPS
    assert speed.min() >= 0 and 12.0 < speed.max() < 19.0


def test_traffic_uses_every_approach_and_the_study_lanes(table, site):
    lanes = set(table["laneId"].unique())
    for k in range(4):  # the through lanes of every approach carry vehicles, and so do turn lanes
        assert {10 * k + 2, 10 * k + 3, 10 * k + 4} <= lanes
    assert len(lanes & {1, 11, 21, 31}) >= 2 and len(lanes & {5, 15, 25, 35}) >= 2
    study = table.filter(pl.col("laneId").is_in(site.study_lane_ids))
    assert study["carId"].n_unique() >= 10
    # Southbound on the study lanes: y grows down the image, the course is about +90 degrees.
    assert (study["course"] - 90).abs().median() < 2.0


def test_signal_log_has_the_configured_gaps(session_root, tmp_path, site):
    cfg = dataclasses.replace(SMALL, minutes=3.0, signal_gap_share=0.3, seed=11)
    summary = synthesize_drop(tmp_path / "gappy", cfg, session_root)
    signal = pl.read_csv(summary.drop_dir / citysim.SIGNAL_TIMING_FILE).sort("signal_group", "start_frame")
    gaps = signal.with_columns(pl.col("end_frame").shift(1).over("signal_group").alias("prev_end")).filter(
        pl.col("prev_end").is_not_null() & (pl.col("start_frame") != pl.col("prev_end") + 1))
    assert summary.signal_intervals_removed > 0
    assert gaps.height > 0
    assert signal.height == summary.signal_intervals
    # Without gaps the log tiles the recording exactly, group by group.
    full = synthesize_drop(tmp_path / "full", dataclasses.replace(cfg, signal_gap_share=0.0), session_root)
    s = pl.read_csv(full.drop_dir / citysim.SIGNAL_TIMING_FILE)
    for _, g in s.group_by("signal_group"):
        g = g.sort("start_frame")
        assert g["start_frame"][0] == 0 and g["end_frame"][-1] == 3 * 60 * 30 - 1
        assert (g["start_frame"][1:].to_numpy() == g["end_frame"][:-1].to_numpy() + 1).all()
