"""Reading a drop: accepted and converted to SI, or refused with the file, column, line and value."""

from __future__ import annotations

import codecs
import gzip
import json
import os
import zipfile
from pathlib import Path

import numpy as np
import polars as pl
import pytest

from pipelines import citysim
from pipelines.drops.ingest import (DropChangedError, DropError, HashCache, check_unchanged, file_sha256, ingest_drop,
                              lake_hashes, read_drop, scan_landing)
from pipelines.lake import read_partition
from pipelines.paths import DataRoot
from pipelines.schemas import RawTrajectories, SignalTiming
from tests.conftest import copy_drop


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


# --- issue #11: plausibility bounds, encodings, literal paths, folder names, immutable drops ------

def _swap_frames(d, a=2, b=3):
    """Exchange the frame numbers of two rows of one track: its distance to the line goes back and forth."""
    lines = _traj(d).read_text().splitlines()
    header = lines[0].split(",")
    i = header.index("frameNum")
    ca, cb = lines[a + 1].split(","), lines[b + 1].split(",")
    ca[i], cb[i] = cb[i], ca[i]
    lines[a + 1], lines[b + 1] = ",".join(ca), ",".join(cb)
    _traj(d).write_text("\n".join(lines) + "\n")


IMPLAUSIBLE = {
    # name: (mutation, file, column, line, words in the message)
    "speed 1e308 mph": (lambda d: _edit_csv(_traj(d), 7, "speed", "1e308"), citysim.TRAJECTORIES_FILE, "speed", 9, "above the contract's 120 mph"),
    "speed 130 mph": (lambda d: _edit_csv(_traj(d), 3, "speed", "130"), citysim.TRAJECTORIES_FILE, "speed", 5, "120 mph"),
    "heading 1e9": (lambda d: _edit_csv(_traj(d), 4, "heading", "1e9"), citysim.TRAJECTORIES_FILE, "heading", 6, "one turn"),
    "course -400": (lambda d: _edit_csv(_traj(d), 5, "course", "-400"), citysim.TRAJECTORIES_FILE, "course", 7, "one turn"),
    "position far outside the frame": (lambda d: _edit_csv(_traj(d), 8, "tailYft", "1e12"), citysim.TRAJECTORIES_FILE, "tailYft", 10, "outside the image frame"),
    "negative position past the margin": (lambda d: _edit_csv(_traj(d), 9, "carCenterXft", "-250"), citysim.TRAJECTORIES_FILE, "carCenterXft", 11, "outside the image frame"),
    "frames swapped within a track": (_swap_frames, citysim.TRAJECTORIES_FILE, "frameNum", 5, "frames go back within carId 1's track"),
    "frame past a day": (lambda d: _edit_csv(_traj(d), 299, "frameNum", str(25 * 3600 * 30)), citysim.TRAJECTORIES_FILE, "frameNum", 301, "24 h of recording"),
    "signal frame past a day": (lambda d: _edit_csv(_signal(d), 2, "end_frame", "900000000000"), citysim.SIGNAL_TIMING_FILE, "end_frame", 4, "24 h of recording"),
    "fps past the bound": (lambda d: _meta_edit(d, fps=5000), citysim.DROP_META_FILE, None, None, "'fps' is past the contract's bound"),
    "fps too large for a float": (lambda d: _meta(d).write_text(_meta(d).read_text().replace('"fps": 30', '"fps": 1' + "0" * 400)), citysim.DROP_META_FILE, None, None, "'fps' must be a positive finite number"),
    "drop.json nested too deeply": (lambda d: _meta(d).write_text("[" * 100_000 + "]" * 100_000), citysim.DROP_META_FILE, None, None, "nested too deeply"),
    "huge laneId in the study approach": (lambda d: _meta_edit(d, study_approach={"signal_group": "SBT", "lanes": [2**70], "stop_line_ft": [[1, 2], [3, 4]], "travel_direction": [0, 1]}),
                                          citysim.DROP_META_FILE, None, None, "integer laneIds"),
    "integer out of int64": (lambda d: _edit_csv(_traj(d), 12, "carId", "99999999999999999999999"), citysim.TRAJECTORIES_FILE, "carId", 14, "not an integer"),
}


@pytest.mark.parametrize("case", sorted(IMPLAUSIBLE))
def test_implausible_values_are_refused_with_file_column_line_and_value(tiny_drop, case):
    mutate, file, column, line, words = IMPLAUSIBLE[case]
    mutate(tiny_drop)
    with pytest.raises(DropError) as info:
        read_drop(tiny_drop)
    err = info.value
    assert (err.file.name, err.column, err.line) == (file, column, line), str(err)
    assert words in str(err) and "\n" not in str(err)


def test_the_refused_value_is_the_one_in_the_file_not_the_converted_one(tiny_drop):
    _edit_csv(_traj(tiny_drop), 7, "speed", "1e308")
    with pytest.raises(DropError) as info:
        read_drop(tiny_drop)
    assert info.value.value == "1e+308" and "(value '1e+308')" in str(info.value)


def test_a_synthetic_drop_is_within_the_bounds(small_drop):
    t = read_drop(small_drop).trajectories  # every row of a real SUMO drop, not only the tiny one
    assert t["speed_mps"].max() < 120 * 0.44704


NOT_TEXT = {
    "gzip": (lambda p: p.write_bytes(gzip.compress(p.read_bytes())), "gzip-compressed file"),
    "zip": (lambda p: _zip(p), "zip archive"),
    "binary": (lambda p: p.write_bytes(b"frameNum,carId\x00\x00\x01\x02" + bytes(range(256)) * 4), "binary file"),
    "UTF-16": (lambda p: p.write_bytes(p.read_text().encode("utf-16")), "UTF-16 text"),
    "random bytes": (lambda p: p.write_bytes(np.random.default_rng(0).integers(0, 256, 4096, dtype=np.uint8).tobytes()), ""),
}


def _zip(p: Path) -> None:
    data = p.read_bytes()
    with zipfile.ZipFile(p, "w") as z:
        z.writestr(p.name, data)


@pytest.mark.parametrize("file", [citysim.TRAJECTORIES_FILE, citysim.SIGNAL_TIMING_FILE, citysim.DROP_META_FILE])
@pytest.mark.parametrize("kind", sorted(NOT_TEXT))
def test_a_compressed_or_binary_file_is_refused_in_one_line_naming_it(tiny_drop, file, kind):
    mutate, words = NOT_TEXT[kind]
    mutate(tiny_drop / file)
    with pytest.raises(DropError) as info:
        read_drop(tiny_drop)
    assert info.value.file.name == file and words in str(info.value) and "\n" not in str(info.value)


def test_a_utf8_bom_is_accepted_in_every_file_of_a_drop(tiny_drop):
    for name in citysim.DROP_FILES:
        path = tiny_drop / name
        path.write_bytes(codecs.BOM_UTF8 + path.read_bytes())
    drop = read_drop(tiny_drop)
    assert drop.trajectories.height == 300 and drop.meta.drop_id == "tiny"


def test_invalid_utf8_in_a_text_column_names_its_line(tiny_drop):
    lines = _signal(tiny_drop).read_bytes().split(b"\n")
    lines[3] = b"S\xffBT" + lines[3][3:]
    _signal(tiny_drop).write_bytes(b"\n".join(lines))
    with pytest.raises(DropError) as info:
        read_drop(tiny_drop)
    assert info.value.file.name == citysim.SIGNAL_TIMING_FILE and "not UTF-8" in str(info.value)
    assert info.value.line == 4


def test_paths_are_literal_glob_characters_and_spaces_in_the_parents(small_drop, tmp_path):
    parent = tmp_path / "a,b[1] my * drops?"
    drop = copy_drop(small_drop, parent, "glob_ok", max_rows=200)
    assert read_drop(drop).trajectories.height == 200
    root = DataRoot(tmp_path / "home [2]")
    copy_drop(small_drop, root.landing, "glob_ok", max_rows=200)
    ingested = ingest_drop(root, "glob_ok")
    assert read_partition(root, "raw_trajectories", "glob_ok").height == 200 == ingested.drop.trajectories.height


@pytest.mark.parametrize("name", ["a,b[1]", "my drop", "drøp", "caf\u00e9", "x" * 129, "-lead", "star*"])
def test_a_folder_name_that_is_not_a_drop_id_is_refused_by_every_route(small_drop, tmp_path, name):
    drop = copy_drop(small_drop, tmp_path, name, max_rows=50)
    with pytest.raises(DropError) as info:
        read_drop(drop)
    assert "is not a drop id" in str(info.value) and "ASCII letters" in str(info.value)
    scan = scan_landing(tmp_path)  # what the sensor and `ilsg run` see
    assert scan.complete == [] and name in scan.refused
    assert scan.refused[name] == str(info.value)


def test_a_changed_drop_is_refused_with_both_hashes_and_the_lake_keeps_its_data(small_drop, tmp_path):
    root = DataRoot(tmp_path / "home")
    drop = copy_drop(small_drop, root.landing, "d1", max_rows=200)
    first = ingest_drop(root, "d1")
    old = first.drop.sha256[citysim.TRAJECTORIES_FILE]
    lake_before = root.lake_partition("raw_trajectories", "d1").read_bytes()
    # Another valid file under the same name: the first 150 rows.
    lines = _traj(drop).read_text().splitlines()
    _traj(drop).write_text("\n".join(lines[:151]) + "\n")
    new = file_sha256(_traj(drop))
    with pytest.raises(DropChangedError) as info:
        ingest_drop(root, "d1")
    text = str(info.value)
    assert "'d1'" in text and citysim.TRAJECTORIES_FILE in text and old in text and new in text
    assert "ilsg replace-drop d1" in text and "\n" not in text
    assert [(c.path.name, c.lake_sha256, c.now_sha256) for c in info.value.changes] == [(citysim.TRAJECTORIES_FILE, old, new)]
    assert root.lake_partition("raw_trajectories", "d1").read_bytes() == lake_before
    # Replaced on purpose: the new data and hashes take the old ones' place.
    again = ingest_drop(root, "d1", replace=True)
    assert again.previous["trajectories_csv"] == old
    assert lake_hashes(root, "d1")["trajectories_csv"] == new
    assert read_partition(root, "raw_trajectories", "d1").height == 150
    check_unchanged(root, "d1")  # agrees again


def test_a_changed_drop_is_found_by_its_hash_even_with_the_same_size_and_mtime(small_drop, tmp_path):
    root = DataRoot(tmp_path / "home")
    drop = copy_drop(small_drop, root.landing, "d1", max_rows=200)
    ingest_drop(root, "d1")
    path = _traj(drop)
    st = path.stat()
    data = bytearray(path.read_bytes())
    data[-5] = ord("7") if data[-5] != ord("7") else ord("8")  # one digit, same size
    path.write_bytes(bytes(data))
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns))  # mtime put back: only the ctime tells
    with pytest.raises(DropChangedError):
        check_unchanged(root, "d1", HashCache.of(root))


def test_a_dataset_whose_statistics_are_not_finite_is_not_written(small_drop, tmp_path):
    from pipelines.drops.dataset import build_dataset, normalisation_stats
    from pipelines.drops.mdp import MdpConfig, build_transitions

    drop = read_drop(small_drop)
    t = build_transitions(drop.trajectories, drop.signal_timing, drop.meta).transitions
    assert t.height > 10
    # What a speed of 1e308 mph did before the bound: v = 2.98e306 m/s on a study-lane row.
    extreme = t.with_columns(pl.when(pl.int_range(pl.len()) < 2).then(pl.lit(2.98e306) * (pl.int_range(pl.len()) * 2 - 1))
                             .otherwise(pl.col("v")).alias("v"))
    with pytest.raises(ValueError, match="'v' are not finite"):
        normalisation_stats(extreme)
    with pytest.raises(ValueError, match="not finite"):
        build_dataset({"small": extreme.with_columns(pl.lit("train").alias("x")).drop("x")}, {}, MdpConfig(), "smoke")
    assert all(np.isfinite(v) for s in normalisation_stats(t).values() for v in s.values())
