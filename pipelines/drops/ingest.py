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
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import pandera.polars as pa
import polars as pl

from pipelines import citysim
from pipelines.atomic import write_text_atomic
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
class Drop:
    meta: DropMeta
    trajectories: pl.DataFrame
    signal_timing: pl.DataFrame
    sha256: dict[str, str]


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


def _locate_bad_value(path: Path, columns: dict[str, pl.DataType], error: BaseException) -> DropError:
    """Slow path, only after the typed read failed: find the first value that does not parse."""
    try:
        text = pl.read_csv(path, columns=list(columns), infer_schema=False, encoding="utf8-lossy", glob=False)
    except (pl.exceptions.PolarsError, pl.exceptions.PanicException) as e:
        line = _first_non_utf8_line(path)
        if line is not None:
            return DropError(path, "not UTF-8 text", line=line)
        return DropError(path, f"could not be parsed as CSV: {_first_line(e)}")
    for name, dtype in columns.items():
        col = text[name].str.strip_chars()
        if dtype == pl.String:
            bad = col.str.contains("\ufffd", literal=True).fill_null(False)
            idx = bad.arg_true()
            if len(idx):
                return DropError(path, "not UTF-8 text", column=name, line=int(idx[0]) + 2)
            continue
        as_float = col.cast(pl.Float64, strict=False)
        bad = col.is_not_null() & as_float.is_null()
        if dtype.is_integer():
            out_of_range = as_float.abs() >= 2.0**63
            bad = bad | (as_float.is_not_null() & ((as_float != as_float.round(0)) | out_of_range))
        idx = bad.arg_true()
        if len(idx):
            row = int(idx[0])
            kind = "an integer" if dtype.is_integer() else "a number"
            return DropError(path, f"value is not {kind}", column=name, line=row + 2, value=_short(col[row]))
    line = _first_non_utf8_line(path)
    if line is not None:
        return DropError(path, "not UTF-8 text", line=line)
    return DropError(path, f"could not be parsed as CSV: {_first_line(error)}")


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


def _raise_schema_errors(path: Path, errors: pa.errors.SchemaErrors, to_csv: dict[str, str],
                         source: pl.DataFrame, fps: float) -> None:
    """Turn pandera's failure cases on a converted table into a DropError naming the file's column,
    line and value (the value as the file has it, not converted)."""
    cases = errors.failure_cases.with_columns(
        pl.col("check").replace_strict(_CHECK_ORDER, default=3, return_dtype=pl.Int64).alias("_order"))
    first = cases.sort("index", "_order", nulls_last=True).row(0, named=True)
    check, column, value = first["check"], first["column"], first["failure_case"]
    row = None if first["index"] is None else int(first["index"])
    line = None if row is None else row + 2
    if check == "multiple_fields_uniqueness":
        dup = cases.filter(pl.col("check") == check)
        lines = sorted(int(i) + 2 for i in dup["index"].head(2))
        raise DropError(path, f"duplicated (frameNum, carId) on lines {lines[0]} and {lines[-1]}",
                        column="frameNum, carId", line=lines[0], value=value)
    if check == "frames_increase_within_a_track" and row is not None:
        car = source["carId"][row]
        track = source.with_row_index("_row").filter(pl.col("carId") == car, pl.col("_row") < row)
        before = track.row(-1, named=True)
        raise DropError(path, f"frames go back within carId {car}'s track (frame {before['frameNum']} on line "
                              f"{before['_row'] + 2}, then this one): a track's rows must come in frame order",
                        column="frameNum", line=line, value=str(source["frameNum"][row]))
    csv_col = to_csv.get(column, column)
    if row is not None and csv_col in source.columns:
        value = str(source[csv_col][row])
    if check == "not_nullable":
        message = "value is NaN"
    elif check == "finite":
        message = "value is not finite"
    elif check.startswith(("greater_than_or_equal_to", "less_than_or_equal_to")):
        message = _bound_message(check, csv_col, fps)
    else:
        message = f"fails check {check}"
    raise DropError(path, message, column=csv_col, line=line, value=value)


def _check_inside_frame(path: Path, df: pl.DataFrame, meta: DropMeta) -> None:
    """Every position (the `ft` columns) inside the site's image frame, give or take the margin."""
    frame = get_site(meta.site).frame
    width, height, m = frame.width_px * frame.ft_per_px, frame.height_px * frame.ft_per_px, citysim.FRAME_MARGIN_FT
    bad = {c: ~pl.col(c).is_between(-m, (width if c.endswith("Xft") else height) + m) for c in citysim.FEET_COLUMNS}
    rows = df.select(**{c: e.arg_true().first() for c, e in bad.items()}).row(0, named=True)
    hits = {c: r for c, r in rows.items() if r is not None}
    if hits:
        column = min(hits, key=lambda c: (hits[c], citysim.FEET_COLUMNS.index(c)))
        row = int(hits[column])
        raise DropError(path, f"position outside the image frame of site {meta.site!r} (x 0..{width:g} ft, "
                              f"y 0..{height:g} ft, give or take {m:g} ft; citysim.FRAME_MARGIN_FT)",
                        column=column, line=row + 2, value=str(df[column][row]))


def read_trajectories(drop_dir: Path, meta: DropMeta) -> pl.DataFrame:
    """trajectories.csv as the lake's `RawTrajectories` table: metres, m/s, seconds."""
    path = Path(drop_dir) / citysim.TRAJECTORIES_FILE
    header = _header(path)
    _check_columns(path, header, citysim.REQUIRED_COLUMNS)
    dtypes = {c: (pl.Int64 if c in citysim.INT_COLUMNS else pl.Float64) for c in citysim.REQUIRED_COLUMNS}
    df = _read_typed_csv(path, dtypes)
    if df["frameNum"].min() < 0:
        row = int((df["frameNum"] < 0).arg_true()[0])
        raise DropError(path, "frame numbers start at 0", column="frameNum", line=row + 2, value=str(df["frameNum"][row]))
    out = df.select(
        pl.lit(meta.drop_id).alias("drop_id"),
        pl.col("frameNum").alias("frame"),
        pl.col("carId").alias("car_id"),
        (pl.col("frameNum") / meta.fps).alias("t_s"),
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
    # Converted values keep the CSV's NaN/inf/negatives in the same rows, so the contract's
    # check names the file's line and column (via LAKE_TO_CSV).
    try:
        out = RawTrajectories.validate(out, lazy=True)
    except pa.errors.SchemaErrors as e:
        _raise_schema_errors(path, e, citysim.LAKE_TO_CSV, df, meta.fps)
    _check_inside_frame(path, df, meta)
    return out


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


def read_drop(drop_dir: Path) -> Drop:
    """Read and validate a whole drop; raises DropError on the first problem found."""
    drop_dir = Path(drop_dir)
    if not drop_dir.is_dir():
        raise DropError(drop_dir, "not a folder")
    check_drop_id(drop_dir)
    before = _signature(drop_dir)
    meta = read_drop_meta(drop_dir)
    signal = read_signal_timing(drop_dir, meta)
    traj = read_trajectories(drop_dir, meta)
    hashes = source_hashes(drop_dir)
    if _signature(drop_dir) != before:
        raise DropError(drop_dir, "the drop's files changed while they were read (still being copied?): "
                                  "read it again once the copy is done")
    return Drop(meta, traj, signal, hashes)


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


def ingest_drop(root: DataRoot, drop_id: str, *, replace: bool = False) -> Ingested:
    """Validate `landing/<drop_id>/` and write its three lake partitions; nothing is written on bad input.

    A drop already in the lake is immutable: files that changed since are refused with
    DropChangedError, unless `replace` (a replacement on purpose: the new files and hashes take
    the old ones' place).
    """
    folder = root.landing / drop_id
    check_drop_id(folder)
    previous = lake_hashes(root, drop_id)
    cache = HashCache.of(root)
    if previous and not replace:
        check_unchanged(root, drop_id, cache)
    drop = read_drop(folder)
    traj, signal, meta = drop.trajectories, drop.signal_timing, drop.meta
    duration_s = float(traj["t_s"].max() - traj["t_s"].min())
    manifest = meta.manifest_row(drop.sha256, duration_s, traj.height, traj["car_id"].n_unique())
    paths = {RAW_TRAJECTORIES.name: RAW_TRAJECTORIES.write(root, drop_id, traj),
             RAW_SIGNAL_TIMING.name: RAW_SIGNAL_TIMING.write(root, drop_id, signal),
             # last: a drop is in the lake once its manifest (and so its hashes) is
             DROP_MANIFEST.name: DROP_MANIFEST.write(root, drop_id, manifest)}
    for name, digest in drop.sha256.items():
        cache.remember(folder / name, digest)
    cache.save()
    return Ingested(drop, paths, duration_s, previous)
