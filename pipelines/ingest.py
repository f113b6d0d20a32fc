"""Reading a CitySim drop: refuse bad input with an error that names the file, column and line,
and convert what is good to the lake's SI tables (`schemas.RawTrajectories`, `schemas.SignalTiming`).
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import pandera.polars as pa
import polars as pl

from pipelines import citysim
from pipelines.schemas import RawTrajectories, SignalTiming
from pipelines.sites import SITE_NAMES, get_site


class DropError(ValueError):
    """A drop that cannot be read, with where the problem is: file, column, line (1 = header), value."""

    def __init__(self, file: Path | str, message: str, *, column: str | None = None,
                 line: int | None = None, value: object = None):
        self.file, self.message, self.column, self.line, self.value = Path(file), message, column, line, value
        where = [str(file)]
        if column is not None:
            where.append(f"column {column!r}")
        if line is not None:
            where.append(f"line {line}")
        text = ", ".join(where) + f": {message}"
        if value is not None:
            text += f" (value {value!r})"
        super().__init__(text)


@dataclass(frozen=True)
class DropMeta:
    """drop.json, checked, with the site's default study approach filled in when it is omitted."""

    drop_id: str
    site: str
    fps: float
    study_approach: dict
    study_approach_is_default: bool
    extra: dict = field(default_factory=dict)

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
            **{f"sha256_{name.replace('.', '_')}": [digest] for name, digest in sorted(sha256.items())},
        })

    @staticmethod
    def file_hashes(manifest: pl.DataFrame) -> dict[str, str]:
        """The drop's files and their sha256 from its `drop_manifest` row (file name with `_` for `.`)."""
        row = manifest.row(0, named=True)
        return {k.removeprefix("sha256_"): v for k, v in row.items() if k.startswith("sha256_")}

    @classmethod
    def from_manifest(cls, manifest: pl.DataFrame) -> "DropMeta":
        row = manifest.row(0, named=True)
        return cls(row["drop_id"], row["site"], float(row["fps"]), json.loads(row["study_approach_json"]),
                   bool(row["study_approach_is_default"]))


@dataclass(frozen=True)
class Drop:
    meta: DropMeta
    trajectories: pl.DataFrame
    signal_timing: pl.DataFrame
    sha256: dict[str, str]


def is_complete(drop_dir: Path) -> bool:
    """A drop is complete once its drop.json is there (it is written last)."""
    return (Path(drop_dir) / citysim.DROP_META_FILE).is_file()


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def source_hashes(drop_dir: Path) -> dict[str, str]:
    names = (citysim.TRAJECTORIES_FILE, citysim.SIGNAL_TIMING_FILE, citysim.DROP_META_FILE)
    return {n: file_sha256(Path(drop_dir) / n) for n in names if (Path(drop_dir) / n).is_file()}


# ----------------------------------------------------------------------------------------- drop.json

def _number(path: Path, obj: dict, key: str, *, positive: bool = False) -> float:
    v = obj.get(key)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or (positive and v <= 0):
        raise DropError(path, f"{key!r} must be a {'positive ' if positive else ''}finite number", value=v)
    return float(v)


def _point(path: Path, v: object, key: str) -> list[float]:
    if (not isinstance(v, (list, tuple)) or len(v) != 2
            or not all(isinstance(c, (int, float)) and not isinstance(c, bool) and math.isfinite(c) for c in v)):
        raise DropError(path, f"{key!r} must be a pair of finite numbers", value=v)
    return [float(v[0]), float(v[1])]


def read_drop_meta(drop_dir: Path) -> DropMeta:
    drop_dir = Path(drop_dir)
    path = drop_dir / citysim.DROP_META_FILE
    if not path.is_file():
        raise DropError(path, "missing: a drop needs drop.json (drop_id, site, fps, optional study_approach)")
    try:
        raw = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as e:
        raise DropError(path, f"malformed JSON: {e.msg} at column {e.colno}", line=e.lineno) from None
    except UnicodeDecodeError as e:
        raise DropError(path, f"not UTF-8 text: {e.reason}") from None
    if not isinstance(raw, dict):
        raise DropError(path, "must be a JSON object", value=type(raw).__name__)
    drop_id = raw.get("drop_id")
    if not isinstance(drop_id, str) or not drop_id:
        raise DropError(path, "'drop_id' must be a non-empty string", value=drop_id)
    if drop_id != drop_dir.name:
        raise DropError(path, f"'drop_id' differs from the drop's folder name {drop_dir.name!r}", value=drop_id)
    site = raw.get("site")
    if site not in SITE_NAMES:
        raise DropError(path, f"'site' must be one of {list(SITE_NAMES)}", value=site)
    fps = _number(path, raw, "fps", positive=True)
    approach = raw.get("study_approach")
    is_default = approach is None
    if is_default:
        approach = get_site(site).default_study_approach()
    else:
        approach = _check_study_approach(path, approach)
    known = {"drop_id", "site", "fps", "study_approach"}
    return DropMeta(drop_id, site, fps, approach, is_default, {k: v for k, v in raw.items() if k not in known})


def _check_study_approach(path: Path, a: object) -> dict:
    if not isinstance(a, dict):
        raise DropError(path, "'study_approach' must be an object", value=a)
    group = a.get("signal_group")
    if not isinstance(group, str) or not group:
        raise DropError(path, "'study_approach.signal_group' must be a non-empty string", value=group)
    lanes = a.get("lanes")
    if not isinstance(lanes, list) or not lanes or not all(isinstance(x, int) and not isinstance(x, bool) for x in lanes):
        raise DropError(path, "'study_approach.lanes' must be a non-empty list of integer laneIds", value=lanes)
    line = a.get("stop_line_ft")
    if not isinstance(line, list) or len(line) != 2:
        raise DropError(path, "'study_approach.stop_line_ft' must be two points [[x1, y1], [x2, y2]]", value=line)
    p1, p2 = (_point(path, p, "study_approach.stop_line_ft") for p in line)
    if p1 == p2:
        raise DropError(path, "'study_approach.stop_line_ft' needs two distinct points", value=line)
    direction = _point(path, a.get("travel_direction"), "study_approach.travel_direction")
    if math.hypot(*direction) == 0:
        raise DropError(path, "'study_approach.travel_direction' must not be zero", value=direction)
    return {"signal_group": group, "lanes": lanes, "stop_line_ft": [p1, p2], "travel_direction": direction}


# ------------------------------------------------------------------------------------------- CSV

def _header(path: Path) -> list[str]:
    if not path.is_file():
        raise DropError(path, "missing file")
    with open(path, encoding="utf-8-sig", newline="") as f:
        first = f.readline()
    if not first.strip():
        raise DropError(path, "empty file: no header and no rows")
    return [c.strip().strip('"') for c in first.rstrip("\r\n").split(",")]


def _check_columns(path: Path, header: list[str], required: tuple[str, ...]) -> None:
    missing = [c for c in required if c not in header]
    if missing:
        raise DropError(path, f"missing required column(s): {', '.join(missing)}", column=missing[0])
    dupes = sorted({c for c in header if header.count(c) > 1 and c in required})
    if dupes:
        raise DropError(path, "column appears more than once", column=dupes[0])


def _locate_bad_value(path: Path, columns: dict[str, pl.DataType]) -> DropError:
    """Slow path, only after the typed read failed: find the first value that does not parse."""
    text = pl.read_csv(path, columns=list(columns), infer_schema=False, encoding="utf8-lossy")
    for name, dtype in columns.items():
        col = text[name].str.strip_chars()
        as_float = col.cast(pl.Float64, strict=False)
        bad = col.is_not_null() & as_float.is_null()
        if dtype.is_integer():
            bad = bad | (as_float.is_not_null() & (as_float != as_float.round(0)))
        idx = bad.arg_true()
        if len(idx):
            row = int(idx[0])
            kind = "an integer" if dtype.is_integer() else "a number"
            return DropError(path, f"value is not {kind}", column=name, line=row + 2, value=col[row])
    return DropError(path, "could not be parsed as CSV")


def _read_typed_csv(path: Path, columns: dict[str, pl.DataType]) -> pl.DataFrame:
    try:
        df = pl.read_csv(path, columns=list(columns), schema_overrides=columns, raise_if_empty=False)
    except pl.exceptions.ComputeError:
        raise _locate_bad_value(path, columns) from None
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


def _raise_schema_errors(path: Path, errors: pa.errors.SchemaErrors, to_csv: dict[str, str]) -> None:
    """Turn pandera's failure cases on a converted table into a DropError naming the file's column."""
    cases = errors.failure_cases.sort("index", nulls_last=True)
    first = cases.row(0, named=True)
    check, column, value = first["check"], first["column"], first["failure_case"]
    line = None if first["index"] is None else int(first["index"]) + 2
    if check == "multiple_fields_uniqueness":
        dup = cases.filter(pl.col("check") == check)
        lines = sorted(int(i) + 2 for i in dup["index"].head(2))
        raise DropError(path, f"duplicated (frameNum, carId) on lines {lines[0]} and {lines[-1]}",
                        column="frameNum, carId", line=lines[0], value=value)
    csv_col = to_csv.get(column, column)
    if check == "not_nullable":
        message = "value is NaN"
    elif check == "finite":
        message = "value is not finite"
    elif check.startswith("greater_than_or_equal_to") and csv_col == "speed":
        message = "speed is negative"
    elif check.startswith("greater_than_or_equal_to"):
        message = f"value is negative ({check})"
    else:
        message = f"fails check {check}"
    raise DropError(path, message, column=csv_col, line=line, value=value)


def read_trajectories(drop_dir: Path, meta: DropMeta) -> pl.DataFrame:
    """trajectories.csv as the lake's `RawTrajectories` table: metres, m/s, seconds."""
    path = Path(drop_dir) / citysim.TRAJECTORIES_FILE
    header = _header(path)
    _check_columns(path, header, citysim.REQUIRED_COLUMNS)
    dtypes = {c: (pl.Int64 if c in citysim.INT_COLUMNS else pl.Float64) for c in citysim.REQUIRED_COLUMNS}
    df = _read_typed_csv(path, dtypes)
    if df["frameNum"].min() < 0:
        row = int((df["frameNum"] < 0).arg_true()[0])
        raise DropError(path, "frame numbers start at 0", column="frameNum", line=row + 2, value=df["frameNum"][row])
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
        return RawTrajectories.validate(out, lazy=True)
    except pa.errors.SchemaErrors as e:
        _raise_schema_errors(path, e, citysim.LAKE_TO_CSV)
    raise AssertionError("unreachable")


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
        raise DropError(path, f"unknown signal state; expected one of G, Y, R or green, yellow, red",
                        column="state", line=row + 2, value=df["state"][row])
    for col in ("start_frame", "end_frame"):
        if df[col].min() < 0:
            row = int((df[col] < 0).arg_true()[0])
            raise DropError(path, "frames start at 0", column=col, line=row + 2, value=df[col][row])
    backwards = (df["start_frame"] > df["end_frame"]).arg_true()
    if len(backwards):
        row = int(backwards[0])
        raise DropError(path, "start_frame is after end_frame", column="end_frame", line=row + 2,
                        value=df["end_frame"][row])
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
        raise DropError(path, f"no interval for the study approach's signal group; groups present: {sorted(groups)}",
                        column="signal_group", value=meta.study_approach["signal_group"])
    return SignalTiming.validate(out)


def read_drop(drop_dir: Path) -> Drop:
    """Read and validate a whole drop; raises DropError on the first problem found."""
    drop_dir = Path(drop_dir)
    if not drop_dir.is_dir():
        raise DropError(drop_dir, "not a folder")
    meta = read_drop_meta(drop_dir)
    signal = read_signal_timing(drop_dir, meta)
    traj = read_trajectories(drop_dir, meta)
    return Drop(meta, traj, signal, source_hashes(drop_dir))
