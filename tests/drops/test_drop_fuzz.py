"""A fuzz test of the drop reader (issue #11): random mutations of a valid drop — truncation, byte
flips, column drops and shuffles, swapped rows, encodings, compression, extreme numbers, broken
JSON — never raise anything but the reader's own DropError, and never write to the lake.

Each example ingests the mutated drop through `ingest_drop` (what the `raw_drop` asset calls) into
a fresh data root; an accepted drop must be in the lake whole and satisfy the contract, a refused
one must leave the lake empty. Deterministic (derandomized, no example database); the number of
cases tried and their outcomes are printed (`pytest -s`) and asserted.
"""

from __future__ import annotations

import codecs
import collections
import gzip
import json
import os
import shutil
import tempfile
from pathlib import Path

import polars as pl
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pipelines import citysim
from pipelines.drops.ingest import DropError, ingest_drop
from pipelines.paths import DataRoot
from pipelines.schemas import RawTrajectories, SignalTiming
from tests.conftest import copy_drop

#: Cases per run: a few hundred keep `make test` fast; ILSG_FUZZ_EXAMPLES=5000 digs deeper.
EXAMPLES = int(os.environ.get("ILSG_FUZZ_EXAMPLES", "250"))
FILES = (citysim.TRAJECTORIES_FILE, citysim.SIGNAL_TIMING_FILE, citysim.DROP_META_FILE)
CSV_FILES = FILES[:2]
EXTREMES = ("1e308", "-1e308", "1e309", "nan", "NaN", "inf", "-inf", "9223372036854775808", "-9223372036854775809",
            "-0", "1e-320", "", " ", "0x10", "1_000", " 5 ", "\u0661\u0662", "12.5", "-1", "1e6", "130", "abc",
            "\"quoted\"", "\"unterminated", "a\nb", "\u00e9", "\x00", "G", "red", "x" * 5000)
JSON_VALUES = (None, True, 0, -1, 1e308, 10**400, "", "x" * 300, [], {}, [1], [[1, 2], [1, 2]], {"a": 1},
               [[0, 0], [1e308, 1]], "university_alafaya", 30, [2, 3, 4])

#: Outcome of every example tried: "accepted", or "refused: <file>".
OUTCOMES: collections.Counter = collections.Counter()


@pytest.fixture(scope="module")
def base_drop(small_drop, tmp_path_factory) -> Path:
    """A valid drop of 40 trajectory rows (cheap to copy and read hundreds of times)."""
    return copy_drop(small_drop, tmp_path_factory.mktemp("fuzz_base"), "fuzz", max_rows=40)


# --- mutations: each takes (folder, data drawn by Hypothesis) and changes one file -----------------

def _csv_lines(path: Path) -> list[str]:
    return path.read_bytes().decode("utf-8", "replace").split("\n")


def truncate(folder: Path, data) -> None:
    path = folder / data.draw(st.sampled_from(FILES))
    raw = path.read_bytes()
    path.write_bytes(raw[: data.draw(st.integers(0, len(raw)))])


def flip_bytes(folder: Path, data) -> None:
    path = folder / data.draw(st.sampled_from(FILES))
    raw = bytearray(path.read_bytes())
    if not raw:
        return
    for _ in range(data.draw(st.integers(1, 8))):
        raw[data.draw(st.integers(0, len(raw) - 1))] = data.draw(st.integers(0, 255))
    path.write_bytes(bytes(raw))


def drop_column(folder: Path, data) -> None:
    path = folder / data.draw(st.sampled_from(CSV_FILES))
    rows = [line.split(",") for line in _csv_lines(path)]
    k = data.draw(st.integers(0, len(rows[0]) - 1))
    path.write_text("\n".join(",".join(r[:k] + r[k + 1:]) for r in rows))


def shuffle_columns(folder: Path, data) -> None:
    path = folder / data.draw(st.sampled_from(CSV_FILES))
    rows = [line.split(",") for line in _csv_lines(path)]
    order = data.draw(st.permutations(range(len(rows[0]))))
    path.write_text("\n".join(",".join(r[i] if i < len(r) else "" for i in order) for r in rows))


def swap_rows(folder: Path, data) -> None:
    path = folder / data.draw(st.sampled_from(CSV_FILES))
    lines = _csv_lines(path)
    if len(lines) < 3:
        return
    a, b = data.draw(st.integers(1, len(lines) - 2)), data.draw(st.integers(1, len(lines) - 2))
    lines[a], lines[b] = lines[b], lines[a]
    path.write_text("\n".join(lines))


def extreme_value(folder: Path, data) -> None:
    path = folder / data.draw(st.sampled_from(CSV_FILES))
    lines = _csv_lines(path)
    if len(lines) < 2:
        return
    header = lines[0].split(",")
    row = data.draw(st.integers(1, max(1, len(lines) - 2)))
    cells = lines[row].split(",")
    col = data.draw(st.sampled_from(header))
    i = header.index(col)
    if i < len(cells):
        cells[i] = data.draw(st.sampled_from(EXTREMES))
    lines[row] = ",".join(cells)
    path.write_text("\n".join(lines))


def encode(folder: Path, data) -> None:
    path = folder / data.draw(st.sampled_from(FILES))
    text = path.read_bytes().decode("utf-8", "replace")
    how = data.draw(st.sampled_from(["utf-16", "utf-16-le", "utf-32", "latin-1 with accents", "bom", "crlf", "gzip",
                                     "cr only", "tabs"]))
    if how in ("utf-16", "utf-16-le", "utf-32"):
        path.write_bytes(text.encode(how))
    elif how == "latin-1 with accents":
        path.write_bytes(text.replace("G", "\u00c9", 1).encode("latin-1", "replace"))
    elif how == "bom":
        path.write_bytes(codecs.BOM_UTF8 + text.encode())
    elif how == "crlf":
        path.write_bytes(text.replace("\n", "\r\n").encode())
    elif how == "gzip":
        path.write_bytes(gzip.compress(text.encode()))
    elif how == "cr only":
        path.write_bytes(text.replace("\n", "\r").encode())
    else:
        path.write_bytes(text.replace(",", "\t").encode())


def break_json(folder: Path, data) -> None:
    path = folder / citysim.DROP_META_FILE
    try:
        meta = json.loads(path.read_text())
        meta["study_approach"]["lanes"]
    except (ValueError, TypeError, KeyError):  # already broken by an earlier mutation
        return
    keys = ["drop_id", "site", "fps", "study_approach", "study_approach.lanes", "study_approach.stop_line_ft",
            "study_approach.travel_direction", "study_approach.signal_group"]
    key = data.draw(st.sampled_from(keys))
    target, name = (meta["study_approach"], key.split(".")[1]) if "." in key else (meta, key)
    if data.draw(st.booleans()):
        target.pop(name, None)
    else:
        target[name] = data.draw(st.sampled_from(JSON_VALUES))
    path.write_text(json.dumps(meta))


MUTATIONS = (truncate, flip_bytes, drop_column, shuffle_columns, swap_rows, extreme_value, encode, break_json)


def _files_under(path: Path) -> list[Path]:
    return [p for p in path.rglob("*") if p.is_file()] if path.exists() else []


@settings(max_examples=EXAMPLES, derandomize=True, database=None, deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture,
                                 HealthCheck.data_too_large])
@given(data=st.data())
def test_mutated_drops_raise_only_drop_errors_and_never_write_to_the_lake(base_drop, data):
    with tempfile.TemporaryDirectory(prefix="ilsg-fuzz-") as tmp:
        root = DataRoot(Path(tmp) / "home")
        folder = root.landing / "fuzz"
        shutil.copytree(base_drop, folder)
        for mutation in data.draw(st.lists(st.sampled_from(MUTATIONS), min_size=1, max_size=3), label="mutations"):
            mutation(folder, data)
        try:
            ingested = ingest_drop(root, "fuzz")
        except DropError as e:
            OUTCOMES[f"refused: {e.file.name}"] += 1
            assert "\n" not in str(e), "a refusal is one line"
            assert _files_under(root.lake) == [], "a refused drop writes nothing to the lake"
            return
        OUTCOMES["accepted"] += 1
        lake = {p.parent.parent.name for p in _files_under(root.lake)}
        assert lake == {"raw_trajectories", "raw_signal_timing", "drop_manifest"}
        RawTrajectories.validate(pl.read_parquet(root.lake_partition("raw_trajectories", "fuzz")))
        SignalTiming.validate(pl.read_parquet(root.lake_partition("raw_signal_timing", "fuzz")))
        assert ingested.drop.trajectories.height > 0


def test_the_fuzz_tried_its_cases(request):
    """Runs after the fuzz test (file order): how many cases it tried, and what became of them."""
    if not OUTCOMES:
        pytest.skip("the fuzz test did not run in this session")
    total = sum(OUTCOMES.values())
    print(f"\ndrop fuzz: {total} cases: " + ", ".join(f"{k} {v}" for k, v in sorted(OUTCOMES.items())))
    assert total >= EXAMPLES * 0.9
    assert OUTCOMES["accepted"] > 0 and sum(v for k, v in OUTCOMES.items() if k.startswith("refused")) > EXAMPLES / 2
