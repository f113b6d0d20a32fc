"""Drops in bounded memory (issue #14): trajectories.csv read in pieces, the MDP built bucket by
bucket, a synthetic drop written in runs — each gives exactly what the whole table at once gives:
the same rows, the same refusals (file, column, line), the same bytes."""

from __future__ import annotations

import hashlib
from pathlib import Path

import polars as pl
import pytest

from pipelines import citysim
from pipelines.drops import synth
from pipelines.drops.ingest import DropError, ingest_drop, read_drop
from pipelines.drops.mdp import build_transitions
from pipelines.hashing import file_sha256
from pipelines.paths import DataRoot
from tests.conftest import SMALL, copy_drop

#: Piece sizes: about 12 rows (about 400 bytes a row), 50 rows, the whole file.
PIECES = (5_000, 20_000, 1 << 30)


def test_a_drop_read_in_pieces_equals_the_drop_read_whole(small_drop, tmp_path):
    drop = copy_drop(small_drop, tmp_path, "part", max_rows=5_000)  # 2 MB: a hundred pieces of 20 kB
    whole = read_drop(drop, chunk_bytes=1 << 30)
    assert whole.sha256[citysim.TRAJECTORIES_FILE] == file_sha256(drop / citysim.TRAJECTORIES_FILE)
    for size in (20_000, 200_000):
        pieces = read_drop(drop, chunk_bytes=size)
        assert pieces.trajectories.equals(whole.trajectories) and pieces.trajectories.schema == whole.trajectories.schema
        assert pieces.sha256 == whole.sha256 and pieces.summary == whole.summary
    assert whole.summary.rows == whole.trajectories.height
    assert whole.summary.vehicles == whole.trajectories["car_id"].n_unique()


def _edit(lines: list[str], row: int, column: str, value: str) -> None:
    header = lines[0].split(",")
    cells = lines[row + 1].split(",")
    cells[header.index(column)] = value
    lines[row + 1] = ",".join(cells)


#: Two problems far apart (in different pieces): the one a check of the whole file names wins.
#: name: (mutation of the lines, column, line, words in the message)
FAR_APART = {
    "a row duplicated 245 rows later": (lambda lines: lines.insert(251, lines[6]), "frameNum, carId", 7,
                                        "duplicated (frameNum, carId) on lines 7 and 252"),
    "two rows of a track swapped far apart": (
        lambda lines: lines.__setitem__(slice(None), lines[:11] + [lines[201]] + lines[12:201] + [lines[11]] + lines[202:]),
        "frameNum", 13, "frames go back within carId 1's track (frame 200 on line 12, then this one)"),
    "an unparsable value late, a NaN early": (
        lambda lines: (_edit(lines, 5, "speed", "nan"), _edit(lines, 280, "headXft", "abc")), "headXft", 282,
        "value is not a number"),
    "an empty value late, a bound broken early": (
        lambda lines: (_edit(lines, 3, "speed", "1e9"), _edit(lines, 290, "laneId", "")), "laneId", 292, "empty value"),
    "a negative frame late, a NaN early": (
        lambda lines: (_edit(lines, 10, "speed", "nan"), _edit(lines, 260, "frameNum", "-5")), "frameNum", 262,
        "frame numbers start at 0"),
    "a bound broken late, a position outside the frame early": (
        lambda lines: (_edit(lines, 200, "speed", "130"), _edit(lines, 5, "tailYft", "1e12")), "speed", 202,
        "above the contract's 120 mph"),
    "three columns of one row": (
        lambda lines: (_edit(lines, 150, "heading", "1e9"), _edit(lines, 150, "course", "-1e9"),
                       _edit(lines, 150, "speed", "-3")), "speed", 152, "speed is negative"),
}


@pytest.mark.parametrize("case", sorted(FAR_APART))
def test_problems_in_different_pieces_are_named_as_a_check_of_the_whole_file_names_them(tiny_drop, case):
    mutate, column, line, words = FAR_APART[case]
    path = tiny_drop / citysim.TRAJECTORIES_FILE
    lines = path.read_text().splitlines()
    mutate(lines)
    path.write_text("\n".join(lines) + "\n")
    errors = []
    for size in PIECES:
        with pytest.raises(DropError) as info:
            read_drop(tiny_drop, chunk_bytes=size)
        errors.append(str(info.value))
        assert (info.value.file.name, info.value.column, info.value.line) == (citysim.TRAJECTORIES_FILE, column, line)
        assert words in str(info.value)
    assert len(set(errors)) == 1, errors


def test_an_ingest_streams_the_drop_into_the_lake_and_a_refused_one_leaves_nothing(small_drop, tmp_path):
    root = DataRoot(tmp_path / "home")
    copy_drop(small_drop, root.landing, "d1", max_rows=2_000)
    ingested = ingest_drop(root, "d1", chunk_bytes=50_000)
    lake = pl.read_parquet(root.lake_partition("raw_trajectories", "d1"))
    assert lake.equals(read_drop(root.landing / "d1").trajectories)
    assert ingested.drop.trajectories.equals(lake)  # loaded from the lake partition when asked for
    manifest = pl.read_parquet(root.lake_partition("drop_manifest", "d1")).row(0, named=True)
    assert (manifest["rows"], manifest["vehicles"]) == (lake.height, lake["car_id"].n_unique())
    assert manifest["duration_s"] == float(lake["t_s"].max() - lake["t_s"].min())
    # A problem in the last piece: the pieces before it were streamed, and nothing of them remains.
    other = DataRoot(tmp_path / "other")
    bad = copy_drop(small_drop, other.landing, "d2", max_rows=2_000)
    lines = (bad / citysim.TRAJECTORIES_FILE).read_text().splitlines()
    _edit(lines, 1_990, "speed", "-1")
    (bad / citysim.TRAJECTORIES_FILE).write_text("\n".join(lines) + "\n")
    with pytest.raises(DropError, match="line 1992: speed is negative"):
        ingest_drop(other, "d2", chunk_bytes=50_000)
    assert not other.lake.exists() or not any(other.lake.rglob("*"))


def test_transitions_built_bucket_by_bucket_equal_one_bucket(small_drop, tmp_path):
    drop = read_drop(small_drop)
    whole = build_transitions(drop.trajectories, drop.signal_timing, drop.meta, bucket_rows=10**9)
    assert whole.transitions.height > 100
    path = tmp_path / "raw.parquet"
    drop.trajectories.write_parquet(path)
    for raw, rows in ((drop.trajectories, 5_000), (path, 20_000), (pl.scan_parquet(path), 10**9)):
        build = build_transitions(raw, drop.signal_timing, drop.meta, bucket_rows=rows, scratch=tmp_path)
        assert build.transitions.equals(whole.transitions) and build.transitions.schema == whole.transitions.schema
        assert build.accounting.equals(whole.accounting)
        assert (build.spat.repaired_s, build.spat.gaps) == (whole.spat.repaired_s, whole.spat.gaps)
    assert list(tmp_path.iterdir()) == [path]  # the buckets' files are gone


def test_a_synthetic_drop_written_in_runs_is_byte_identical_to_one_written_at_once(session_root, tmp_path, monkeypatch):
    once = synth.synthesize_drop(tmp_path / "once", SMALL, session_root)
    monkeypatch.setattr(synth, "WRITE_ROWS", 3_000)
    runs = synth.synthesize_drop(tmp_path / "runs", SMALL, session_root)
    assert runs.rows > 10 * synth.WRITE_ROWS  # written in many runs
    for name in (citysim.TRAJECTORIES_FILE, citysim.SIGNAL_TIMING_FILE):
        assert _sha(tmp_path / "once" / name) == _sha(tmp_path / "runs" / name)
    assert (once.rows, once.trajectories, once.study_trajectories) == (runs.rows, runs.trajectories,
                                                                       runs.study_trajectories)


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()
