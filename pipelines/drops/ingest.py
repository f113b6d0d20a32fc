"""Reading a CitySim drop: refuse bad input with an error that names the file, column and line,
and convert what is good to the lake's SI tables (`schemas.RawTrajectories`, `schemas.SignalTiming`).

Every way a drop can be bad ends in one `DropError` (a one-line message naming the file): a
missing, empty, compressed, binary or non-UTF-8 file, a CSV polars cannot parse, a value that
breaks the contract or its plausibility bounds (`pipelines.citysim`), a malformed drop.json, a
folder name that is not a drop id. Paths are literal: no glob is ever expanded. A drop is
immutable once ingested: `ingest_drop` refuses files whose sha256 differ from the lake's
(`DropChangedError`) unless the drop is replaced on purpose.
"""

from __future__ import annotations

import codecs
import csv
import hashlib
import json
import math
import os
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import pandera.polars as pa
import polars as pl
import pyarrow.parquet as pq

from pipelines import citysim
from pipelines.atomic import atomic_path, write_text_atomic
from pipelines.hashing import file_sha256
from pipelines.lake import DROP_MANIFEST, RAW_SIGNAL_TIMING, RAW_TRAJECTORIES
from pipelines.paths import DataRoot
from pipelines.schemas import RawTrajectories, SignalTiming
from pipelines.sites import SITE_NAMES, get_site


class DropError(ValueError):
    """A drop that cannot be read, with where the problem is: file, column, line (1 = header), value."""

    def __init__(self, file: Path | str, message: str, *, column: str | None = None,
                 line: int | None = None, value: object = None):
        self.file, self.message, self.column, self.line, self.value = Path(file), message, column, line, value
        where = [_short(str(file), limit=10_000)]  # a path may hold a newline: the message stays one line
        if column is not None:
            where.append(f"column {column!r}")
        if line is not None:
            where.append(f"line {line}")
        text = ", ".join(where) + f": {message}"
        if value is not None:
            text += f" (value {_short(value)!r})"
        super().__init__(text)


def _short(value: object, limit: int = 60) -> object:
    """A value as an error shows it: long text cut, so that the message stays one line."""
    if isinstance(value, str):
        value = value.replace("\n", "\\n").replace("\r", "\\r")
        return value if len(value) <= limit else value[:limit] + "..."
    return value


@dataclass(frozen=True)
class FileChange:
    """A drop file whose landing copy no longer has the hash the lake recorded (`now` None: it is gone)."""

    path: Path
    lake_sha256: str
    now_sha256: str | None


class DropChangedError(DropError):
    """An ingested drop whose files changed under its id: refused, the lake keeps what it holds."""

    def __init__(self, drop_id: str, changes: list[FileChange]):
        self.drop_id, self.changes = drop_id, changes
        first = changes[0]
        now = "is gone" if first.now_sha256 is None else f"has sha256 {first.now_sha256}"
        others = [c.path.name for c in changes[1:]]
        more = f" (and {', '.join(others)})" if others else ""
        super().__init__(
            first.path,
            f"drop {drop_id!r} changed after it was ingested: the file {now}, the lake holds "
            f"{first.lake_sha256}{more}. A drop is immutable: put the original file back, or replace the "
            f"drop on purpose with `ilsg replace-drop {drop_id}` (it re-ingests the drop and everything downstream)")


@dataclass(frozen=True)
class DropMeta:
    """drop.json, checked, with the site's default study approach filled in when it is omitted."""

    drop_id: str
    site: str
    fps: float
    study_approach: dict
    study_approach_is_default: bool
    extra: dict = field(default_factory=dict)
    #: The folder the drop was read from (absolute), recorded in the manifest.
    source_dir: str | None = None

    def as_dict(self) -> dict:
        return {"drop_id": self.drop_id, "site": self.site, "fps": self.fps,
                "study_approach": self.study_approach, **self.extra}

    def manifest_row(self, sha256: dict[str, str], duration_s: float, rows: int, vehicles: int) -> pl.DataFrame:
        """The drop's row of the lake's `drop_manifest` table."""
        return pl.DataFrame({
            "drop_id": [self.drop_id], "site": [self.site], "fps": [self.fps],
            "study_approach_json": [json.dumps(self.study_approach, sort_keys=True)],
            "study_approach_is_default": [self.study_approach_is_default],
            "duration_s": [duration_s], "rows": [rows], "vehicles": [vehicles],
            "source_dir": [self.source_dir],
            **{f"sha256_{name.replace('.', '_')}": [digest] for name, digest in sorted(sha256.items())},
        }, schema_overrides={"source_dir": pl.String})

    @staticmethod
    def file_hashes(manifest: pl.DataFrame) -> dict[str, str]:
        """The drop's files and their sha256 from its `drop_manifest` row (file name with `_` for `.`)."""
        row = manifest.row(0, named=True)
        return {k.removeprefix("sha256_"): v for k, v in row.items() if k.startswith("sha256_")}

    @classmethod
    def from_manifest(cls, manifest: pl.DataFrame) -> "DropMeta":
        row = manifest.row(0, named=True)
        return cls(row["drop_id"], row["site"], float(row["fps"]), json.loads(row["study_approach_json"]),
                   bool(row["study_approach_is_default"]), source_dir=row.get("source_dir"))


@dataclass(frozen=True)
class TrajectorySummary:
    """What a streamed read counted of trajectories.csv, so that nobody has to load the table for it."""

    rows: int
    vehicles: int
    t_min_s: float
    t_max_s: float

    @property
    def duration_s(self) -> float:
        return float(self.t_max_s - self.t_min_s)


@dataclass(frozen=True)
class Drop:
    """A read and validated drop. Its trajectories are in memory (`read_drop`) or in the parquet file
    they were streamed to (`ingest_drop`), loaded from there only when someone asks for them."""

    meta: DropMeta
    #: The `RawTrajectories` table, or the parquet file that holds it.
    trajectories_source: pl.DataFrame | Path
    signal_timing: pl.DataFrame
    sha256: dict[str, str]
    summary: TrajectorySummary

    @cached_property
    def trajectories(self) -> pl.DataFrame:
        src = self.trajectories_source
        return src if isinstance(src, pl.DataFrame) else pl.read_parquet(src, glob=False)


def is_complete(drop_dir: Path) -> bool:
    """A drop is complete once its drop.json is there (it is written last)."""
    return (Path(drop_dir) / citysim.DROP_META_FILE).is_file()


def source_hashes(drop_dir: Path) -> dict[str, str]:
    names = (citysim.TRAJECTORIES_FILE, citysim.SIGNAL_TIMING_FILE, citysim.DROP_META_FILE)
    return {n: file_sha256(Path(drop_dir) / n) for n in names if (Path(drop_dir) / n).is_file()}


def _stat_key(path: Path) -> list[int]:
    st = os.stat(path)
    return [st.st_ino, st.st_size, st.st_mtime_ns, st.st_ctime_ns]


class HashCache:
    """The sha256 of files, hashed again only when a file's inode, size, mtime or ctime changed.

    Any write to a file, or a new file under its name, changes its ctime, which no user can set;
    so a file whose four stay the same holds the same bytes, and a check of every drop on every
    run and sensor tick costs a `stat` per file instead of reading gigabytes.
    """

    def __init__(self, path: Path | None = None):
        self.path, self._entries, self._dirty = path, {}, False
        if path is not None and path.is_file():
            try:
                self._entries = json.loads(path.read_text())
            except (OSError, ValueError):
                self._entries = {}

    @classmethod
    def of(cls, root: DataRoot) -> "HashCache":
        return cls(root.cache / "sha256.json")

    def sha256(self, path: Path) -> str:
        path = Path(path).absolute()
        key = _stat_key(path)
        entry = self._entries.get(str(path))
        if entry and entry[:4] == key:
            return entry[4]
        digest = file_sha256(path)
        if _stat_key(path) == key:  # not remembered if it changed while being read
            self._entries[str(path)] = [*key, digest]
            self._dirty = True
        return digest

    def remember(self, path: Path, digest: str) -> None:
        """Record a hash just taken by whoever read the file (it is not read again)."""
        path = Path(path).absolute()
        self._entries[str(path)] = [*_stat_key(path), digest]
        self._dirty = True

    def save(self) -> None:
        if self.path is not None and self._dirty:
            write_text_atomic(self.path, json.dumps(self._entries, sort_keys=True))
            self._dirty = False


# ----------------------------------------------------------------------------------- folder names

def _folder_name(drop_dir: Path) -> str:
    """The folder's own name, also for `.` or `a/..` (normalised, symlinks not followed)."""
    return Path(os.path.abspath(drop_dir)).name


def check_drop_id(drop_dir: Path) -> None:
    """Refuse a folder whose name cannot be a drop id (the same rule for every route in)."""
    name = _folder_name(drop_dir)
    if not citysim.DROP_ID.match(name):
        raise DropError(drop_dir, f"the folder's name {name!r} is not a drop id: {citysim.DROP_ID_RULE}")


@dataclass(frozen=True)
class LandingScan:
    """What `landing/` holds: complete drops, folders still waiting for drop.json, folders refused."""

    complete: list[str]
    incomplete: list[str]
    #: folder name -> why it is not a drop (the DropError's message)
    refused: dict[str, str]


def scan_landing(landing: Path) -> LandingScan:
    """The drop folders of `landing/`, as the sensor and `ilsg run` both see them. Hidden folders
    (a copy still under way: `.name.tmp`) and plain files are not drops and are passed over."""
    complete, incomplete, refused = [], [], {}
    if not Path(landing).is_dir():
        return LandingScan([], [], {})
    for folder in sorted(p for p in Path(landing).iterdir() if p.is_dir() and not p.name.startswith(".")):
        try:
            check_drop_id(folder)
        except DropError as e:
            refused[folder.name] = str(e)
            continue
        (complete if is_complete(folder) else incomplete).append(folder.name)
    return LandingScan(complete, incomplete, refused)


# ------------------------------------------------------------------------------------- raw files

#: Leading bytes of files that are not CSV or JSON text.
_MAGIC = ((b"\x1f\x8b", "a gzip-compressed file"), (b"PK\x03\x04", "a zip archive"),
          (b"(\xb5/\xfd", "a zstd-compressed file"), (b"\xfd7zXZ\x00", "an xz-compressed file"),
          (b"7z\xbc\xaf\x27\x1c", "a 7z archive"), (b"\x04\x22\x4d\x18", "an lz4-compressed file"),
          (b"PAR1", "a parquet file"), (b"SQLite format 3\x00", "an SQLite database"))
_WIDE_BOMS = ((codecs.BOM_UTF32_LE, "UTF-32"), (codecs.BOM_UTF32_BE, "UTF-32"),
              (codecs.BOM_UTF16_LE, "UTF-16"), (codecs.BOM_UTF16_BE, "UTF-16"))
_SNIFF_BYTES = 1 << 16


def _sniff_text(path: Path) -> bytes:
    """The file's first bytes, after refusing what cannot be UTF-8 text (compressed, binary, UTF-16)."""
    if not path.exists():
        raise DropError(path, "missing file")
    if not path.is_file():
        raise DropError(path, "not a regular file")
    try:
        with open(path, "rb") as f:
            head = f.read(_SNIFF_BYTES)
    except OSError as e:
        raise DropError(path, f"cannot be read: {e.strerror or e}") from None
    for magic, kind in _MAGIC:
        if head.startswith(magic):
            hint = " (decompress it first)" if "compress" in kind or "archive" in kind else ""
            raise DropError(path, f"{kind}, not UTF-8 text{hint}")
    if head.startswith(b"BZh") and head[3:4].isdigit() and head[4:10] == b"1AY&SY":
        raise DropError(path, "a bzip2-compressed file, not UTF-8 text (decompress it first)")
    for bom, name in _WIDE_BOMS:
        if head.startswith(bom):
            raise DropError(path, f"{name} text: save it as UTF-8")
    if b"\x00" in head:
        raise DropError(path, "a binary file, not UTF-8 text (it holds NUL bytes)",
                        line=head[: head.index(b"\x00")].count(b"\n") + 1)
    return head


def _first_non_utf8_line(path: Path) -> int | None:
    """The first line that is not valid UTF-8 (slow path, only after a read failed)."""
    decoder = codecs.getincrementaldecoder("utf-8")()
    with open(path, "rb") as f:
        for number, raw in enumerate(f, 1):
            try:
                decoder.decode(raw)
            except UnicodeDecodeError:
                return number
    return None


# ----------------------------------------------------------------------------------------- drop.json

def _finite_float(v: object) -> float | None:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return None
    try:
        f = float(v)
    except OverflowError:
        return None
    return f if math.isfinite(f) else None


def _number(path: Path, obj: dict, key: str, *, positive: bool = False, maximum: float | None = None) -> float:
    v = obj.get(key)
    f = _finite_float(v)
    if f is None or (positive and f <= 0):
        raise DropError(path, f"{key!r} must be a {'positive ' if positive else ''}finite number", value=_short(str(v)))
    if maximum is not None and f > maximum:
        raise DropError(path, f"{key!r} is past the contract's bound of {maximum:g}", value=v)
    return f


def _point(path: Path, v: object, key: str) -> list[float]:
    coords = [_finite_float(c) for c in v] if isinstance(v, (list, tuple)) and len(v) == 2 else None
    if coords is None or None in coords:
        raise DropError(path, f"{key!r} must be a pair of finite numbers", value=_short(str(v)))
    return coords


#: laneIds are small integers (the site's lane map); this only keeps them in int64.
_MAX_LANE_ID = 2**31


def read_drop_meta(drop_dir: Path) -> DropMeta:
    drop_dir = Path(drop_dir)
    path = drop_dir / citysim.DROP_META_FILE
    if not path.exists():
        raise DropError(path, "missing: a drop needs drop.json (drop_id, site, fps, optional study_approach)")
    _sniff_text(path)
    try:
        raw = json.loads(path.read_text(encoding="utf-8-sig"))
    except json.JSONDecodeError as e:
        raise DropError(path, f"malformed JSON: {e.msg} at column {e.colno}", line=e.lineno) from None
    except UnicodeDecodeError as e:
        raise DropError(path, f"not UTF-8 text: {e.reason} at byte {e.start}") from None
    except RecursionError:
        raise DropError(path, "malformed JSON: nested too deeply") from None
    except ValueError as e:  # e.g. an integer of more digits than Python converts
        raise DropError(path, f"malformed JSON: {str(e).splitlines()[0]}") from None
    if not isinstance(raw, dict):
        raise DropError(path, "must be a JSON object", value=type(raw).__name__)
    drop_id = raw.get("drop_id")
    if not isinstance(drop_id, str) or not drop_id:
        raise DropError(path, "'drop_id' must be a non-empty string", value=_short(str(drop_id)))
    if drop_id != _folder_name(drop_dir):
        raise DropError(path, f"'drop_id' differs from the drop's folder name {_folder_name(drop_dir)!r}",
                        value=_short(drop_id))
    site = raw.get("site")
    if not isinstance(site, str) or site not in SITE_NAMES:
        raise DropError(path, f"'site' must be one of {list(SITE_NAMES)}", value=_short(str(site)))
    fps = _number(path, raw, "fps", positive=True, maximum=citysim.MAX_FPS)
    approach = raw.get("study_approach")
    is_default = approach is None
    if is_default:
        approach = get_site(site).default_study_approach()
    else:
        approach = _check_study_approach(path, approach)
    known = {"drop_id", "site", "fps", "study_approach"}
    return DropMeta(drop_id, site, fps, approach, is_default, {k: v for k, v in raw.items() if k not in known},
                    source_dir=str(drop_dir.absolute()))


def _check_study_approach(path: Path, a: object) -> dict:
    if not isinstance(a, dict):
        raise DropError(path, "'study_approach' must be an object", value=_short(str(a)))
    group = a.get("signal_group")
    if not isinstance(group, str) or not group:
        raise DropError(path, "'study_approach.signal_group' must be a non-empty string", value=_short(str(group)))
    lanes = a.get("lanes")
    if (not isinstance(lanes, list) or not lanes
            or not all(isinstance(x, int) and not isinstance(x, bool) and abs(x) < _MAX_LANE_ID for x in lanes)):
        raise DropError(path, "'study_approach.lanes' must be a non-empty list of integer laneIds",
                        value=_short(str(lanes)))
    line = a.get("stop_line_ft")
    if not isinstance(line, list) or len(line) != 2:
        raise DropError(path, "'study_approach.stop_line_ft' must be two points [[x1, y1], [x2, y2]]",
                        value=_short(str(line)))
    p1, p2 = (_point(path, p, "study_approach.stop_line_ft") for p in line)
    if p1 == p2:
        raise DropError(path, "'study_approach.stop_line_ft' needs two distinct points", value=_short(str(line)))
    direction = _point(path, a.get("travel_direction"), "study_approach.travel_direction")
    if math.hypot(*direction) == 0:
        raise DropError(path, "'study_approach.travel_direction' must not be zero", value=_short(str(direction)))
    return {"signal_group": group, "lanes": lanes, "stop_line_ft": [p1, p2], "travel_direction": direction}


# ------------------------------------------------------------------------------------------- CSV

def _header(path: Path) -> list[str]:
    head = _sniff_text(path)
    first = head.split(b"\n", 1)[0]
    if len(first) == len(head) == _SNIFF_BYTES:
        raise DropError(path, f"the header line is longer than {_SNIFF_BYTES:,} bytes: not a CitySim CSV", line=1)
    try:
        text = first.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise DropError(path, f"not UTF-8 text: {e.reason} at byte {e.start}", line=1) from None
    if not text.strip():
        raise DropError(path, "empty file: no header and no rows")
    try:
        return next(csv.reader([text.rstrip("\r\n")]))
    except csv.Error as e:
        raise DropError(path, f"the header is not a CSV line: {e}", line=1) from None


def _check_columns(path: Path, header: list[str], required: tuple[str, ...]) -> None:
    missing = [c for c in required if c not in header]
    if missing:
        padded = [h for h in header if h.strip() in missing]
        hint = f" (the header has {padded[0]!r}: no spaces around the names)" if padded else ""
        raise DropError(path, f"missing required column(s): {', '.join(missing)}{hint}", column=missing[0])
    dupes = sorted({c for c in header if header.count(c) > 1 and c in required})
    if dupes:
        raise DropError(path, "column appears more than once", column=dupes[0])


def _first_line(e: BaseException) -> str:
    text = str(e).strip().splitlines()
    return text[0][:200] if text else type(e).__name__


def _first_unparsable(path: Path, text: pl.DataFrame, name: str, dtype: pl.DataType, base: int = 0) -> DropError | None:
    """The first value of column `name` (read as text; rows from `base`) that is not of `dtype`."""
    col = text[name].str.strip_chars()
    if dtype == pl.String:
        bad = col.str.contains("\ufffd", literal=True).fill_null(False)
        idx = bad.arg_true()
        if len(idx):
            return DropError(path, "not UTF-8 text", column=name, line=base + int(idx[0]) + 2)
        return None
    as_float = col.cast(pl.Float64, strict=False)
    bad = col.is_not_null() & as_float.is_null()
    if dtype.is_integer():
        out_of_range = as_float.abs() >= 2.0**63
        bad = bad | (as_float.is_not_null() & ((as_float != as_float.round(0)) | out_of_range))
    idx = bad.arg_true()
    if len(idx):
        row = int(idx[0])
        kind = "an integer" if dtype.is_integer() else "a number"
        return DropError(path, f"value is not {kind}", column=name, line=base + row + 2, value=_short(col[row]))
    return None


def _unparsed(path: Path, error: BaseException) -> DropError:
    """A CSV polars could not parse: its first line that is not UTF-8, else what polars said."""
    line = _first_non_utf8_line(path)
    if line is not None:
        return DropError(path, "not UTF-8 text", line=line)
    return DropError(path, f"could not be parsed as CSV: {_first_line(error)}")


def _locate_bad_value(path: Path, columns: dict[str, pl.DataType], error: BaseException) -> DropError:
    """Slow path, only after the typed read failed: find the first value that does not parse."""
    try:
        text = pl.read_csv(path, columns=list(columns), infer_schema=False, encoding="utf8-lossy", glob=False)
    except (pl.exceptions.PolarsError, pl.exceptions.PanicException) as e:
        return _unparsed(path, e)
    for name, dtype in columns.items():
        bad = _first_unparsable(path, text, name, dtype)
        if bad is not None:
            return bad
    return _unparsed(path, error)


def _read_typed_csv(path: Path, columns: dict[str, pl.DataType]) -> pl.DataFrame:
    try:
        df = pl.read_csv(path, columns=list(columns), schema_overrides=columns, raise_if_empty=False, glob=False)
    except (pl.exceptions.PolarsError, pl.exceptions.PanicException) as e:
        raise _locate_bad_value(path, columns, e) from None
    except OSError as e:
        raise DropError(path, f"cannot be read: {e.strerror or e}") from None
    if df.height == 0:
        raise DropError(path, "empty file: a header but no rows")
    nulls = {c: n for c, n in zip(df.columns, df.null_count().row(0)) if n}
    if nulls:
        name = next(iter(nulls))
        row = int(df[name].is_null().arg_true()[0])
        if row == df.height - 1:
            raise DropError(path, "the last row is incomplete: the file looks truncated", column=name, line=row + 2)
        raise DropError(path, "empty value", column=name, line=row + 2)
    return df


#: When several checks fail on one line, the one the user should fix first.
_CHECK_ORDER = {"not_nullable": 0, "finite": 1, "multiple_fields_uniqueness": 2, "frames_increase_within_a_track": 4}


def _bound_message(check: str, csv_col: str, fps: float) -> str:
    if csv_col == "speed" and check.startswith("greater_than_or_equal_to"):
        return "speed is negative"
    if csv_col == "speed":
        return f"speed is above the contract's {citysim.MAX_SPEED_MPH:g} mph (citysim.MAX_SPEED_MPH)"
    if csv_col in ("heading", "course"):
        return f"an angle beyond one turn either way (±{citysim.MAX_ABS_ANGLE_DEG:g} degrees)"
    if csv_col == "frameNum" and check.startswith("less_than_or_equal_to"):
        return (f"frame number past {citysim.MAX_RECORDING_S / 3600:g} h of recording at {fps:g} fps "
                "(citysim.MAX_RECORDING_S)")
    if check.startswith("greater_than_or_equal_to"):
        return f"value is negative ({check})"
    return f"fails check {check}"


# ------------------------------------------------------------------ trajectories.csv, in pieces

#: Bytes of trajectories.csv read, parsed, checked and converted at a time: the reader holds about
#: this much CSV and its parse at once, whatever the recording's length (issue #14). 96 MiB is about
#: 230,000 rows of a CitySim file with its lat/lon columns.
CHUNK_BYTES = 96 << 20
_MONOTONIC = "frames_increase_within_a_track"
_UNIQUE = "multiple_fields_uniqueness"
_TRAJECTORY_DTYPES = {c: (pl.Int64 if c in citysim.INT_COLUMNS else pl.Float64) for c in citysim.REQUIRED_COLUMNS}


class _CsvPieces:
    """A CSV file as pieces that polars parses exactly as it parses the whole file: each piece is the
    header line followed by a run of whole lines, about `size` bytes. The sha256 of every byte read
    is taken on the way (`sha256` once the pieces are exhausted).

    A piece ends only at a line end. Where a line end could lie inside a quoted field (the file holds
    a `"` from there on) or the header line holds a lone carriage return (a line end polars sees and
    this does not), the rest of the file is one piece: exact for any file, and bounded for every
    CitySim file (numbers only)."""

    def __init__(self, path: Path, size: int = CHUNK_BYTES, digest: bool = True):
        self.path, self.size = path, size
        self._hash = hashlib.sha256() if digest else None
        self.sha256: str | None = None
        #: True once the piece just yielded is the file's last.
        self.last = False

    def _read(self, f) -> bytes:
        try:
            block = f.read(self.size)
        except OSError as e:
            raise DropError(self.path, f"cannot be read: {e.strerror or e}") from None
        if self._hash is not None:
            self._hash.update(block)
        return block

    def __iter__(self) -> Iterator[bytes]:
        try:
            f = open(self.path, "rb")
        except OSError as e:
            raise DropError(self.path, f"cannot be read: {e.strerror or e}") from None
        with f:
            buf, eof = b"", False
            while b"\n" not in buf and not eof:
                block = self._read(f)
                eof = not block
                buf += block
            end = buf.find(b"\n")
            header, tail = (buf[: end + 1], buf[end + 1:]) if end >= 0 else (buf, b"")
            line = header[:-1].removesuffix(b"\r") if end >= 0 else header
            whole = end < 0 or b"\r" in line or b'"' in header or b'"' in tail
            # One block read ahead, so that a piece knows whether it is the file's last; each block is
            # scanned and copied once (into its piece), whatever the piece size.
            block = b"" if eof else self._read(f)
            eof = not block
            while True:
                if not whole and b'"' in block:
                    whole = True
                if whole or eof:
                    parts = [tail, block]
                    while not eof:
                        parts.append(self._read(f))
                        eof = not parts[-1]
                    rest = b"".join(parts)
                    if rest or end < 0:
                        self.last = True
                        yield header + rest
                    break
                cut = block.rfind(b"\n")
                if cut < 0:  # a line longer than a block
                    tail += block
                else:
                    piece = b"".join((header, tail, memoryview(block)[: cut + 1]))
                    tail = block[cut + 1:]
                block = self._read(f)
                eof = not block
                if cut >= 0:
                    self.last = eof and not tail
                    yield piece
                    if self.last:
                        break
        if self._hash is not None:
            self.sha256 = self._hash.hexdigest()


def _parse_piece(piece: bytes, columns: dict[str, pl.DataType]) -> pl.DataFrame:
    return pl.read_csv(piece, columns=list(columns), schema_overrides=columns, raise_if_empty=False)


def _locate_bad_value_in_pieces(path: Path, columns: dict[str, pl.DataType], error: BaseException,
                                chunk_bytes: int) -> DropError:
    """`_locate_bad_value` over the file piece by piece: the first column (in `columns` order) with a
    value that does not parse, and its first line, exactly as the whole-file search finds them."""
    found: dict[str, DropError] = {}
    base = 0
    for piece in _CsvPieces(path, chunk_bytes, digest=False):
        try:
            text = pl.read_csv(piece, columns=list(columns), infer_schema=False, encoding="utf8-lossy")
        except (pl.exceptions.PolarsError, pl.exceptions.PanicException) as e:
            return _unparsed(path, e)
        for name, dtype in columns.items():
            if name not in found:
                bad = _first_unparsable(path, text, name, dtype, base)
                if bad is not None:
                    found[name] = bad
        base += text.height
    for name in columns:
        if name in found:
            return found[name]
    return _unparsed(path, error)


@dataclass
class _TrajectoryScan:
    """What one pass over trajectories.csv found, in the order the checks rank (`_scan_trajectories`)."""

    rows: int = 0
    #: CSV column -> first row (0-based, after the header) with an empty value.
    first_null: dict[str, int] = field(default_factory=dict)
    #: (row, value) of the first negative frame number.
    negative: tuple[int, str] | None = None
    #: The smallest row that breaks the contract (`RawTrajectories`), duplicates across pieces aside.
    contract_row: int | None = None
    #: Rows where a track's frames go back, and the carIds they belong to: a duplicated
    #: (frameNum, carId) always makes its track go back, so only these tracks can hold one.
    monotonic_rows: set[int] = field(default_factory=set)
    suspects: set[int] = field(default_factory=set)
    #: ft column -> (row, value) of its first position outside the site's image frame.
    outside: dict[str, tuple[int, str]] = field(default_factory=dict)
    #: Of the rows written: the time span and the vehicles.
    t_min: float | None = None
    t_max: float | None = None
    car_ids: set[int] = field(default_factory=set)

    @property
    def failed(self) -> bool:
        return bool(self.first_null or self.negative or self.contract_row is not None or self.outside)


def _convert(df: pl.DataFrame, meta: DropMeta, whole: bool = True) -> pl.DataFrame:
    """CitySim's columns as the lake's `RawTrajectories`: metres, m/s, seconds. `whole`: `df` is the
    whole file, not a piece of it."""
    # polars divides a column of two rows or more by a number as a product with its reciprocal, a
    # lone value by a true division (they differ in the last bit): a piece of one row is given the
    # product, as the whole file it belongs to gives it.
    per_frame = 1.0 / meta.fps
    t_s = (pl.col("frameNum") / meta.fps) if whole else (pl.col("frameNum").cast(pl.Float64) * per_frame)
    return df.select(
        pl.lit(meta.drop_id).alias("drop_id"),
        pl.col("frameNum").alias("frame"),
        pl.col("carId").alias("car_id"),
        t_s.alias("t_s"),
        *[
            (pl.col(f"{p}{axis}ft") * citysim.FT_TO_M).alias(f"{lp}_{axis.lower()}_m")
            for p, lp in zip(citysim.POINTS, citysim.LAKE_POINTS)
            for axis in ("X", "Y")
        ],
        (pl.col("speed") * citysim.MPH_TO_MPS).alias("speed_mps"),
        pl.col("heading").alias("heading_deg"),
        pl.col("course").alias("course_deg"),
        pl.col("laneId").alias("lane_id"),
    )


def _frame_bounds(meta: DropMeta) -> dict[str, tuple[float, float]]:
    frame = get_site(meta.site).frame
    width, height, m = frame.width_px * frame.ft_per_px, frame.height_px * frame.ft_per_px, citysim.FRAME_MARGIN_FT
    return {c: (-m, (width if c.endswith("Xft") else height) + m) for c in citysim.FEET_COLUMNS}


def _frame_message(meta: DropMeta) -> str:
    frame = get_site(meta.site).frame
    width, height, m = frame.width_px * frame.ft_per_px, frame.height_px * frame.ft_per_px, citysim.FRAME_MARGIN_FT
    return (f"position outside the image frame of site {meta.site!r} (x 0..{width:g} ft, "
            f"y 0..{height:g} ft, give or take {m:g} ft; citysim.FRAME_MARGIN_FT)")


def _scan_trajectories(path: Path, meta: DropMeta, sink: Callable[[pl.DataFrame], None] | None,
                       chunk_bytes: int = CHUNK_BYTES) -> tuple[_TrajectoryScan, _CsvPieces]:
    """Read, check and convert trajectories.csv piece by piece; `sink` gets every converted piece
    while nothing is wrong. Raises the DropError the whole file deserves: the same file, column,
    line and value as a check of the whole table at once (the order: a value that does not parse,
    an empty file, an empty value, a negative frame, the contract, the image frame)."""
    header = _header(path)
    _check_columns(path, header, citysim.REQUIRED_COLUMNS)
    dtypes = _TRAJECTORY_DTYPES
    names = list(dtypes)
    bounds = _frame_bounds(meta)
    scan = _TrajectoryScan()
    # Per track (carId) so far: its last frame and row, so that frames going back across pieces are seen.
    last = pl.DataFrame(schema={"carId": pl.Int64, "_prev_frame": pl.Int64, "_prev_row": pl.Int64})
    pieces = _CsvPieces(path, chunk_bytes)
    for piece in pieces:
        try:
            df = _parse_piece(piece, dtypes)
        except (pl.exceptions.PolarsError, pl.exceptions.PanicException) as e:
            raise _locate_bad_value_in_pieces(path, dtypes, e, chunk_bytes) from None
        del piece
        base, n = scan.rows, df.height
        scan.rows += n
        if n == 0:
            continue
        for name, count in zip(names, df.null_count().row(0)):
            if count and name not in scan.first_null:
                scan.first_null[name] = base + int(df[name].is_null().arg_true()[0])
        if scan.first_null:
            continue  # an empty value outranks what follows; only unparsable values and earlier columns' gaps still matter
        if scan.negative is None and df["frameNum"].min() < 0:
            row = int((df["frameNum"] < 0).arg_true()[0])
            scan.negative = (base + row, str(df["frameNum"][row]))
        if scan.negative is not None:
            continue
        out = _convert(df, meta, whole=base == 0 and pieces.last)
        # Tracks whose frames go back: within the piece, and from the track's last row in earlier pieces.
        rowed = df.select("frameNum", "carId").with_row_index("_row", offset=base).with_columns(pl.col("_row").cast(pl.Int64))
        back = rowed.join(last, on="carId", how="left").filter(
            pl.when(pl.col("carId").is_first_distinct()).then(pl.col("frameNum") <= pl.col("_prev_frame"))
            .otherwise(pl.col("frameNum").diff().over("carId") <= 0).fill_null(False))
        tail = rowed.group_by("carId").agg(pl.col("frameNum").last().alias("_prev_frame"),
                                           pl.col("_row").last().alias("_prev_row"))
        last = pl.concat([last.join(tail, on="carId", how="anti"), tail])
        if back.height:
            scan.monotonic_rows.update(back["_row"].to_list())
            scan.suspects.update(back["carId"].to_list())
            scan.contract_row = min(scan.contract_row if scan.contract_row is not None else math.inf, back["_row"].min())
        if scan.contract_row is None or base < scan.contract_row:
            try:
                RawTrajectories.validate(out, lazy=True)
            except pa.errors.SchemaErrors as e:
                rows = e.failure_cases["index"].drop_nulls()
                first = base + int(rows.min()) if len(rows) else base
                scan.contract_row = min(scan.contract_row if scan.contract_row is not None else math.inf, first)
        if scan.contract_row is not None:
            continue
        if not scan.outside:
            hits = df.select(**{c: (~pl.col(c).is_between(lo, hi)).arg_true().first() for c, (lo, hi) in bounds.items()}
                             ).row(0, named=True)
            for column, row in hits.items():
                if row is not None:
                    scan.outside[column] = (base + int(row), str(df[column][int(row)]))
        if scan.outside:
            continue
        if sink is not None:
            sink(out)
        t = out["t_s"]
        scan.t_min = t.min() if scan.t_min is None else min(scan.t_min, t.min())
        scan.t_max = t.max() if scan.t_max is None else max(scan.t_max, t.max())
        scan.car_ids.update(out["car_id"].unique().to_list())
    if scan.rows == 0:
        raise DropError(path, "empty file: a header but no rows")
    if scan.first_null:
        name = next(c for c in names if c in scan.first_null)
        row = scan.first_null[name]
        if row == scan.rows - 1:
            raise DropError(path, "the last row is incomplete: the file looks truncated", column=name, line=row + 2)
        raise DropError(path, "empty value", column=name, line=row + 2)
    if scan.negative is not None:
        row, value = scan.negative
        raise DropError(path, "frame numbers start at 0", column="frameNum", line=row + 2, value=value)
    if scan.contract_row is not None:
        raise _contract_error(path, meta, scan, chunk_bytes)
    if scan.outside:
        column = min(scan.outside, key=lambda c: (scan.outside[c][0], citysim.FEET_COLUMNS.index(c)))
        row, value = scan.outside[column]
        raise DropError(path, _frame_message(meta), column=column, line=row + 2, value=value)
    return scan, pieces


def _typed_rows(path: Path, columns: dict[str, pl.DataType], chunk_bytes: int) -> Iterator[tuple[int, pl.DataFrame]]:
    """(first row, parsed piece) of a file already read once without a parse error."""
    base = 0
    for piece in _CsvPieces(path, chunk_bytes, digest=False):
        df = _parse_piece(piece, columns)
        yield base, df
        base += df.height


def _contract_error(path: Path, meta: DropMeta, scan: _TrajectoryScan, chunk_bytes: int) -> DropError:
    """The DropError for the first row that breaks `RawTrajectories`, as a check of the whole
    table names it (`_CHECK_ORDER`), found with two more passes over the file: the rows of the
    tracks whose frames go back (only those can hold a duplicated (frameNum, carId), within a
    piece or across pieces), then the offending row and its twins."""
    keys = {"frameNum": pl.Int64, "carId": pl.Int64}
    suspects = pl.Series(sorted(scan.suspects), dtype=pl.Int64).implode()
    tracks = pl.concat([df.with_row_index("_row", offset=base).with_columns(pl.col("_row").cast(pl.Int64))
                        .filter(pl.col("carId").is_in(suspects))
                        for base, df in _typed_rows(path, keys, chunk_bytes)])
    dup = tracks.filter(pl.struct("frameNum", "carId").is_duplicated())
    dup_rows = dup["_row"].sort()
    row = min(scan.contract_row, int(dup_rows[0])) if len(dup_rows) else scan.contract_row
    # The row, the rows that duplicate it, and the track's row before it.
    key = dup.filter(pl.col("_row") == row).select("frameNum", "carId").rows()
    twins = (dup.filter((pl.col("frameNum") == key[0][0]) & (pl.col("carId") == key[0][1]))["_row"].to_list()
             if key else [row])
    parts = []
    for base, df in _typed_rows(path, _TRAJECTORY_DTYPES, chunk_bytes):
        if base > max(twins):
            break
        parts.append(df.with_row_index("_row", offset=base).with_columns(pl.col("_row").cast(pl.Int64))
                     .filter(pl.col("_row").is_in(pl.Series(twins, dtype=pl.Int64).implode())))
    source = pl.concat(parts).sort("_row")
    src = source.filter(pl.col("_row") == row).row(0, named=True)
    at = source["_row"].to_list().index(row)
    # The contract's own failure cases at that row; its track check compares neighbouring rows, so
    # whether the row's frames go back is taken from the whole file instead.
    try:
        RawTrajectories.validate(_convert(source.drop("_row"), meta, whole=False), lazy=True)
        cases = pl.DataFrame(schema={"failure_case": pl.String, "check": pl.String, "column": pl.String,
                                     "index": pl.Int32})
    except pa.errors.SchemaErrors as e:
        cases = e.failure_cases.filter((pl.col("index") == at) & (pl.col("check") != _MONOTONIC))
    if row in scan.monotonic_rows:
        cases = pl.concat([cases, pl.DataFrame({"failure_case": [None], "check": [_MONOTONIC], "column": [None],
                                                "index": [at]}, schema_overrides={"failure_case": pl.String,
                                                                                  "column": pl.String,
                                                                                  "index": cases.schema["index"]})],
                          how="diagonal_relaxed")
    cases = cases.with_columns(
        pl.col("check").replace_strict(_CHECK_ORDER, default=3, return_dtype=pl.Int64).alias("_order"))
    line = row + 2
    if cases.height == 0:  # a check of the whole table only (none is defined that could fail here)
        return DropError(path, "breaks the trajectory contract (schemas.RawTrajectories)", line=line)
    first = cases.sort("index", "_order", nulls_last=True).row(0, named=True)
    check, column, value = first["check"], first["column"], first["failure_case"]
    if check == _UNIQUE:
        lines = sorted(int(i) + 2 for i in dup_rows.head(2))
        return DropError(path, f"duplicated (frameNum, carId) on lines {lines[0]} and {lines[-1]}",
                         column="frameNum, carId", line=lines[0], value=value)
    if check == _MONOTONIC:
        car = src["carId"]
        before = tracks.filter((pl.col("carId") == car) & (pl.col("_row") < row)).row(-1, named=True)
        return DropError(path, f"frames go back within carId {car}'s track (frame {before['frameNum']} on line "
                               f"{before['_row'] + 2}, then this one): a track's rows must come in frame order",
                         column="frameNum", line=line, value=str(src["frameNum"]))
    csv_col = citysim.LAKE_TO_CSV.get(column, column)
    if csv_col in src:
        value = str(src[csv_col])
    if check == "not_nullable":
        message = "value is NaN"
    elif check == "finite":
        message = "value is not finite"
    elif check.startswith(("greater_than_or_equal_to", "less_than_or_equal_to")):
        message = _bound_message(check, csv_col, meta.fps)
    else:
        message = f"fails check {check}"
    return DropError(path, message, column=csv_col, line=line, value=value)


def read_trajectories(drop_dir: Path, meta: DropMeta) -> pl.DataFrame:
    """trajectories.csv as the lake's `RawTrajectories` table: metres, m/s, seconds."""
    parts: list[pl.DataFrame] = []
    _scan_trajectories(Path(drop_dir) / citysim.TRAJECTORIES_FILE, meta, parts.append)
    return pl.concat(parts) if len(parts) > 1 else parts[0]


def read_signal_timing(drop_dir: Path, meta: DropMeta) -> pl.DataFrame:
    """signal_timing.csv as the lake's `SignalTiming` table, states normalised to G/Y/R."""
    path = Path(drop_dir) / citysim.SIGNAL_TIMING_FILE
    header = _header(path)
    _check_columns(path, header, citysim.SIGNAL_TIMING_COLUMNS)
    df = _read_typed_csv(path, {"signal_group": pl.String, "state": pl.String,
                                "start_frame": pl.Int64, "end_frame": pl.Int64})
    state = df["state"].str.strip_chars().str.to_lowercase().replace_strict(
        citysim.SIGNAL_STATES, default=None, return_dtype=pl.String)
    if state.null_count():
        row = int(state.is_null().arg_true()[0])
        raise DropError(path, "unknown signal state; expected one of G, Y, R or green, yellow, red",
                        column="state", line=row + 2, value=_short(df["state"][row]))
    last_frame = int(citysim.MAX_RECORDING_S * meta.fps)
    for col in ("start_frame", "end_frame"):
        if df[col].min() < 0:
            row = int((df[col] < 0).arg_true()[0])
            raise DropError(path, "frames start at 0", column=col, line=row + 2, value=str(df[col][row]))
        if df[col].max() > last_frame:
            row = int((df[col] > last_frame).arg_true()[0])
            raise DropError(path, f"frame number past {citysim.MAX_RECORDING_S / 3600:g} h of recording at "
                                  f"{meta.fps:g} fps (citysim.MAX_RECORDING_S)", column=col, line=row + 2,
                            value=str(df[col][row]))
    backwards = (df["start_frame"] > df["end_frame"]).arg_true()
    if len(backwards):
        row = int(backwards[0])
        raise DropError(path, "start_frame is after end_frame", column="end_frame", line=row + 2,
                        value=str(df["end_frame"][row]))
    out = df.select(
        pl.lit(meta.drop_id).alias("drop_id"),
        pl.col("signal_group").str.strip_chars(),
        state.alias("state"),
        "start_frame",
        "end_frame",
        (pl.col("start_frame") / meta.fps).alias("start_s"),
        ((pl.col("end_frame") + 1) / meta.fps).alias("end_s"),
    ).sort("signal_group", "start_frame")
    groups = set(out["signal_group"].unique())
    if meta.study_approach["signal_group"] not in groups:
        raise DropError(path, f"no interval for the study approach's signal group; groups present: "
                              f"{_short(str(sorted(groups)), 200)}",
                        column="signal_group", value=_short(meta.study_approach["signal_group"]))
    try:
        return SignalTiming.validate(out)
    except (pa.errors.SchemaError, pa.errors.SchemaErrors) as e:  # the checks above should leave nothing
        raise DropError(path, f"breaks the signal timing contract: {_first_line(e)}") from None


def read_drop(drop_dir: Path, *, sink: Callable[[pl.DataFrame], None] | None = None,
              chunk_bytes: int = CHUNK_BYTES) -> Drop:
    """Read and validate a whole drop; raises DropError on the first problem found.

    trajectories.csv is read piece by piece (`chunk_bytes` of CSV at a time). Without `sink`
    the converted pieces are gathered into `Drop.trajectories`; with one, each goes to the sink
    while the file is good and none is kept, so the read holds one piece at a time, however long
    the recording (a refusal can come after the sink got pieces: the sink's output is then void)."""
    drop_dir = Path(drop_dir)
    if not drop_dir.is_dir():
        raise DropError(drop_dir, "not a folder")
    check_drop_id(drop_dir)
    before = _signature(drop_dir)
    meta = read_drop_meta(drop_dir)
    signal = read_signal_timing(drop_dir, meta)
    parts: list[pl.DataFrame] = []
    scan, pieces = _scan_trajectories(drop_dir / citysim.TRAJECTORIES_FILE, meta,
                                      parts.append if sink is None else sink, chunk_bytes)
    hashes = {citysim.TRAJECTORIES_FILE: pieces.sha256,  # taken while it was read: the file is read once
              **{n: file_sha256(drop_dir / n) for n in (citysim.SIGNAL_TIMING_FILE, citysim.DROP_META_FILE)}}
    if _signature(drop_dir) != before:
        raise DropError(drop_dir, "the drop's files changed while they were read (still being copied?): "
                                  "read it again once the copy is done")
    summary = TrajectorySummary(scan.rows, len(scan.car_ids), scan.t_min, scan.t_max)
    traj = (pl.concat(parts) if len(parts) > 1 else parts[0]) if sink is None else None
    return Drop(meta, traj, signal, hashes, summary)


class ParquetSink:
    """Converted pieces appended to one parquet file as they come: zstd with statistics (the lake), or
    for a scratch file only the `columns` someone reads, uncompressed (`compression="none"`)."""

    def __init__(self, path: Path, *, columns: tuple[str, ...] | None = None, compression: str = "zstd"):
        self.path, self._writer = Path(path), None
        self.columns, self.compression = columns, compression

    def __call__(self, df: pl.DataFrame) -> None:
        table = (df if self.columns is None else df.select(self.columns)).to_arrow()
        if self._writer is None:
            # Dictionary pages only for the columns of few values: on the float columns they cost
            # half the write (measured on a 480,000-row piece: 0.52 s with, 0.28 s without).
            few = [c for c in ("drop_id", "lane_id") if c in table.schema.names]
            self._writer = pq.ParquetWriter(self.path, table.schema, compression=self.compression,
                                            write_statistics=True, use_dictionary=few)
        self._writer.write_table(table)

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None


def _signature(drop_dir: Path) -> list:
    out = []
    for name in citysim.DROP_FILES:
        try:
            out.append(_stat_key(drop_dir / name))
        except OSError:
            out.append(None)
    return out


# ------------------------------------------------------------------------ the lake: immutable drops

def lake_hashes(root: DataRoot, drop_id: str) -> dict[str, str] | None:
    """The sha256 of each file of an ingested drop, as its `drop_manifest` partition recorded them
    (file name with `_` for `.`); None when the drop was never ingested."""
    path = DROP_MANIFEST.path(root, drop_id)
    if not path.is_file():
        return None
    return DropMeta.file_hashes(pl.read_parquet(path, glob=False))


def changed_files(root: DataRoot, drop_id: str, cache: HashCache | None = None) -> list[FileChange]:
    """The files of an ingested drop whose landing copy no longer has the lake's sha256.

    A drop whose landing folder is gone is not a change (its data stays in the lake); a file
    gone from a folder that is still there is one.
    """
    lake = lake_hashes(root, drop_id)
    folder = root.landing / drop_id
    if not lake or not folder.is_dir():
        return []
    cache = cache or HashCache()
    changes = []
    for name in citysim.DROP_FILES:
        recorded = lake.get(name.replace(".", "_"))
        if recorded is None:
            continue
        path = folder / name
        try:
            now = cache.sha256(path) if path.is_file() else None
        except OSError:
            now = None
        if now != recorded:
            changes.append(FileChange(path, recorded, now))
    return changes


def check_unchanged(root: DataRoot, drop_id: str, cache: HashCache | None = None) -> None:
    """Raise DropChangedError if an ingested drop's files changed under its id."""
    changes = changed_files(root, drop_id, cache)
    if changes:
        raise DropChangedError(drop_id, changes)


@dataclass(frozen=True)
class Ingested:
    """A drop written to the lake: what was read, where it went, and the hashes it replaced."""

    drop: Drop
    paths: dict[str, Path]
    duration_s: float
    #: The lake's hashes before (None: a new drop); they differ from `drop.sha256` only for a replacement.
    previous: dict[str, str] | None


def ingest_drop(root: DataRoot, drop_id: str, *, replace: bool = False, chunk_bytes: int = CHUNK_BYTES) -> Ingested:
    """Validate `landing/<drop_id>/` and write its three lake partitions; nothing is written on bad input.

    trajectories.csv streams into its partition's parquet file (a temporary name beside it,
    renamed only once the whole drop is good), so the memory it takes does not grow with the
    recording. A drop already in the lake is immutable: files that changed since are refused with
    DropChangedError, unless `replace` (a replacement on purpose: the new files and hashes take
    the old ones' place).
    """
    folder = root.landing / drop_id
    check_drop_id(folder)
    previous = lake_hashes(root, drop_id)
    cache = HashCache.of(root)
    if previous and not replace:
        check_unchanged(root, drop_id, cache)
    traj_path = RAW_TRAJECTORIES.path(root, drop_id)
    with atomic_path(traj_path, remove_new_folders=True) as tmp:
        sink = ParquetSink(tmp)
        try:
            drop = read_drop(folder, sink=sink, chunk_bytes=chunk_bytes)
        finally:
            sink.close()
    drop = Drop(drop.meta, traj_path, drop.signal_timing, drop.sha256, drop.summary)
    meta, summary = drop.meta, drop.summary
    manifest = meta.manifest_row(drop.sha256, summary.duration_s, summary.rows, summary.vehicles)
    paths = {RAW_TRAJECTORIES.name: traj_path,
             RAW_SIGNAL_TIMING.name: RAW_SIGNAL_TIMING.write(root, drop_id, drop.signal_timing),
             # last: a drop is in the lake once its manifest (and so its hashes) is
             DROP_MANIFEST.name: DROP_MANIFEST.write(root, drop_id, manifest)}
    for name, digest in drop.sha256.items():
        cache.remember(folder / name, digest)
    cache.save()
    return Ingested(drop, paths, summary.duration_s, previous)
