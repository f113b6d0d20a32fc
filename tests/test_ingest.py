"""Reading a drop: accepted and converted to SI, or refused with the file, column, line and value."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import polars as pl
import pytest

from pipelines import citysim
from pipelines.ingest import DropError, read_drop
from pipelines.schemas import RawTrajectories, SignalTiming


def _edit_csv(path: Path, row: int, column: str, value: str) -> None:
    lines = path.read_text().splitlines()
    header = lines[0].split(",")
    cells = lines[row + 1].split(",")
    cells[header.index(column)] = value
    lines[row + 1] = ",".join(cells)
    path.write_text("\n".join(lines) + "\n")


def test_a_good_drop_is_read_in_si_units(tiny_drop):
    drop = read_drop(tiny_drop)
    raw = pl.read_csv(tiny_drop / citysim.TRAJECTORIES_FILE)
    t = drop.trajectories
    RawTrajectories.validate(t)
    SignalTiming.validate(drop.signal_timing)
    assert t.height == raw.height == 300
    np.testing.assert_allclose(t["center_x_m"], raw["carCenterXft"] * 0.3048)
    np.testing.assert_allclose(t["bbox3_y_m"], raw["boundingBox3Yft"] * 0.3048)
    np.testing.assert_allclose(t["speed_mps"], raw["speed"] * 0.44704)
    np.testing.assert_allclose(t["t_s"], raw["frameNum"] / 30.0)
    assert (t["drop_id"] == "tiny").all()
    assert set(drop.sha256) == {citysim.TRAJECTORIES_FILE, citysim.SIGNAL_TIMING_FILE, citysim.DROP_META_FILE}
    assert all(len(h) == 64 for h in drop.sha256.values())


def test_signal_states_accept_words_and_any_case(tiny_drop):
    path = tiny_drop / citysim.SIGNAL_TIMING_FILE
    text = path.read_text()
    path.write_text(text.replace(",G,", ",green,").replace(",Y,", ",Yellow,").replace(",R,", ",r,"))
    assert set(read_drop(tiny_drop).signal_timing["state"]) == {"G", "Y", "R"}


def test_a_missing_study_approach_takes_the_site_default(tiny_drop, site):
    meta_path = tiny_drop / citysim.DROP_META_FILE
    meta = json.loads(meta_path.read_text())
    del meta["study_approach"]
    meta_path.write_text(json.dumps(meta))
    drop = read_drop(tiny_drop)
    assert drop.meta.study_approach_is_default
    assert drop.meta.study_approach == site.default_study_approach()


def test_extra_columns_are_ignored_and_optional_geo_columns_may_be_absent(tiny_drop):
    path = tiny_drop / citysim.TRAJECTORIES_FILE
    df = pl.read_csv(path).drop(citysim.GEO_COLUMNS).with_columns(pl.lit("x").alias("annotator"))
    df.write_csv(path)
    assert read_drop(tiny_drop).trajectories.height == 300


def _traj(d):
    return d / citysim.TRAJECTORIES_FILE


def _signal(d):
    return d / citysim.SIGNAL_TIMING_FILE


def _meta(d):
    return d / citysim.DROP_META_FILE


def _drop_column(d, column="speed"):
    pl.read_csv(_traj(d)).drop(column).write_csv(_traj(d))


def _duplicate_row(d):
    lines = _traj(d).read_text().splitlines()
    lines.insert(6, lines[5])
    _traj(d).write_text("\n".join(lines) + "\n")


def _truncate(d):
    data = _traj(d).read_bytes()
    _traj(d).write_bytes(data[: data.rstrip(b"\n").rfind(b"\n") + 40])


def _meta_edit(d, **changes):
    meta = json.loads(_meta(d).read_text())
    meta.update(changes)
    _meta(d).write_text(json.dumps(meta))


BAD_INPUTS = {
    # name: (mutation, file, column (... = any one), line, words in the message)
    "missing column": (lambda d: _drop_column(d, "speed"), citysim.TRAJECTORIES_FILE, "speed", None, "missing required column"),
    "non-numeric value": (lambda d: _edit_csv(_traj(d), 4, "carCenterXft", "abc"), citysim.TRAJECTORIES_FILE, "carCenterXft", 6, "not a number"),
    "non-integer frame": (lambda d: _edit_csv(_traj(d), 9, "frameNum", "12.5"), citysim.TRAJECTORIES_FILE, "frameNum", 11, "not an integer"),
    "NaN": (lambda d: _edit_csv(_traj(d), 9, "speed", "NaN"), citysim.TRAJECTORIES_FILE, "speed", 11, "NaN"),
    "inf": (lambda d: _edit_csv(_traj(d), 6, "headYft", "inf"), citysim.TRAJECTORIES_FILE, "headYft", 8, "not finite"),
    "negative speed": (lambda d: _edit_csv(_traj(d), 2, "speed", "-1.5"), citysim.TRAJECTORIES_FILE, "speed", 4, "negative"),
    "empty value": (lambda d: _edit_csv(_traj(d), 20, "laneId", ""), citysim.TRAJECTORIES_FILE, "laneId", 22, "empty value"),
    "duplicated frame and car": (_duplicate_row, citysim.TRAJECTORIES_FILE, "frameNum, carId", 6, "duplicated"),
    "empty file": (lambda d: _traj(d).write_text(""), citysim.TRAJECTORIES_FILE, None, None, "empty file"),
    "header only": (lambda d: _traj(d).write_text(_traj(d).read_text().splitlines()[0] + "\n"), citysim.TRAJECTORIES_FILE, None, None, "no rows"),
    "truncated file": (_truncate, citysim.TRAJECTORIES_FILE, ..., 301, "truncated"),
    "missing trajectories": (lambda d: _traj(d).unlink(), citysim.TRAJECTORIES_FILE, None, None, "missing file"),
    "unknown signal state": (lambda d: _edit_csv(_signal(d), 1, "state", "B"), citysim.SIGNAL_TIMING_FILE, "state", 3, "unknown signal state"),
    "signal interval backwards": (lambda d: _edit_csv(_signal(d), 0, "end_frame", "-0") or _edit_csv(_signal(d), 0, "start_frame", "50"),
                                  citysim.SIGNAL_TIMING_FILE, "end_frame", 2, "after end_frame"),
    "missing signal column": (lambda d: pl.read_csv(_signal(d)).drop("state").write_csv(_signal(d)), citysim.SIGNAL_TIMING_FILE, "state", None, "missing required column"),
    "missing drop.json": (lambda d: _meta(d).unlink(), citysim.DROP_META_FILE, None, None, "missing"),
    "malformed drop.json": (lambda d: _meta(d).write_text('{"drop_id": "tiny", "site": '), citysim.DROP_META_FILE, None, 1, "malformed JSON"),
    "drop_id differs from folder": (lambda d: _meta_edit(d, drop_id="other"), citysim.DROP_META_FILE, None, None, "folder name"),
    "unknown site": (lambda d: _meta_edit(d, site="nowhere"), citysim.DROP_META_FILE, None, None, "'site' must be one of"),
    "bad fps": (lambda d: _meta_edit(d, fps=0), citysim.DROP_META_FILE, None, None, "'fps' must be a positive"),
    "bad study approach": (lambda d: _meta_edit(d, study_approach={"signal_group": "SBT", "lanes": [2], "stop_line_ft": [[1, 2]], "travel_direction": [0, 1]}),
                           citysim.DROP_META_FILE, None, None, "stop_line_ft"),
}


@pytest.mark.parametrize("case", sorted(BAD_INPUTS))
def test_bad_input_is_refused_with_file_column_and_line(tiny_drop, case):
    mutate, file, column, line, words = BAD_INPUTS[case]
    mutate(tiny_drop)
    with pytest.raises(DropError) as info:
        read_drop(tiny_drop)
    err = info.value
    assert err.file.name == file
    assert err.column == column or (column is ... and err.column in citysim.REQUIRED_COLUMNS)
    assert err.line == line
    assert words in str(err)
    assert file in str(err) and (column in (None, ...) or repr(column) in str(err))
