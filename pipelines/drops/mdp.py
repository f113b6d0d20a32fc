"""From one drop's raw tables to MDP transitions (DESIGN.md "MDP transitions", paper §3 and §4.4).

Choices made here, each documented in the README:
- speed is smoothed with a centred rolling mean over one decision interval (0.5 s) before the
  2 Hz resampling, so tracker noise does not become acceleration and jerk;
- the 2 Hz grid is aligned on the drop's frame numbers (every 15th frame at 30 fps), so ego
  and leader are sampled at the same instants;
- accelerations in the state are backward differences (what has been observed at t); the
  action is the forward difference (v[t+1] − v[t]) / 0.5, clipped to the action bounds, and
  jerk is the change of the clipped action over the step;
- an episode is the last contiguous stretch of a vehicle's samples on the study lanes before
  the stop line, moving along the travel direction; its last transition is `terminal` when
  it reaches the stop line and `truncated` otherwise (left the view or the study lanes);
- the leader is the nearest vehicle in the same lane and frame that is nearer the stop line,
  whether or not it makes an episode itself; inside the intersection box (laneId 0) there is
  no lane, hence no leader;
- r_slow looks at v of the state s, TTC at t+1 (DESIGN.md).
"""

from __future__ import annotations

import hashlib
import json
import math
import tempfile
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path

import numpy as np
import polars as pl
import pyarrow.parquet as pq

from pipelines import features as F
from pipelines.citysim import FT_TO_M
from pipelines.drops.ingest import DropMeta
from pipelines.rewards import RewardConfig, reward_parts, time_to_collision, total_reward
from pipelines.schemas import MdpAccounting, MdpTransitions
from pipelines.sites import get_site
from pipelines.spat import SpatTimeline, repair_timeline

DROP_REASONS = ("not_on_study_lanes", "wrong_direction", "no_transition", "path_too_short")
#: CitySim laneId of the intersection box (the site's lane map; SUMO's internal lanes).
INTERSECTION_LANE_ID = 0


@dataclass(frozen=True)
class MdpConfig:
    """How transitions are built. The variants of the paper's §5.4 are fields here, recorded in lineage."""

    #: Decision interval (s): the 2 Hz grid.
    step_s: float = F.STEP_S
    #: Episodes must cover more than this much of the approach (m); shorter ones are fragments.
    min_path_m: float = 20.0
    #: Window of the centred rolling mean on speed before resampling (s).
    speed_smoothing_s: float = 0.5
    #: A vehicle whose course deviates more than this from the travel direction is not southbound.
    max_heading_deviation_deg: float = 45.0
    #: Keep dv and da in the state (False: the RelVel− ablation).
    relative_motion: bool = True
    #: Keep the SPaT features in the state (False: the SPaT− ablation).
    spat: bool = True
    #: Reward weights and terms (Jerk−, SlowPen− and the weight study live there).
    reward: RewardConfig = field(default_factory=RewardConfig)
    #: Share of episodes held out for validation.
    validation_share: float = 0.2
    #: Seed of the episode split (a hash of the seed and the episode id decides).
    split_seed: int = 0

    def state_features(self) -> tuple[str, ...]:
        return F.state_features(relative_motion=self.relative_motion, spat=self.spat)

    def as_dict(self) -> dict:
        return asdict(self)

    def config_hash(self) -> str:
        return hashlib.sha256(json.dumps(self.as_dict(), sort_keys=True).encode()).hexdigest()[:16]

    @classmethod
    def from_dict(cls, data: dict) -> "MdpConfig":
        """Strict: an unknown key is an error, so a typo cannot silently fall back to a default."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown MDP config field(s) {unknown}; known: {sorted(known)}")
        data = dict(data)
        if "reward" in data:
            rknown = {f.name for f in fields(RewardConfig)}
            runknown = sorted(set(data["reward"]) - rknown)
            if runknown:
                raise ValueError(f"unknown reward config field(s) {runknown}; known: {sorted(rknown)}")
            data["reward"] = RewardConfig(**data["reward"])
        return cls(**data)

    def variant(self, name: str) -> "MdpConfig":
        """The named ablation of this config (paper §5.4.1)."""
        if name == "full":
            return self
        if name == "relvel_minus":
            return replace(self, relative_motion=False)
        if name == "spat_minus":
            return replace(self, spat=False)
        if name == "jerk_minus":
            return replace(self, reward=replace(self.reward, jerk_term=False))
        if name == "slowpen_minus":
            return replace(self, reward=replace(self.reward, slow_penalty_term=False))
        raise ValueError(f"unknown variant {name!r}; known: {', '.join(VARIANTS)}")


VARIANTS = ("full", "relvel_minus", "spat_minus", "jerk_minus", "slowpen_minus")


@dataclass(frozen=True)
class MdpBuild:
    transitions: pl.DataFrame
    accounting: pl.DataFrame
    spat: SpatTimeline
    config: MdpConfig

    @property
    def drop_counts(self) -> dict[str, int]:
        counts = dict(self.accounting.filter(~pl.col("kept")).group_by("reason").len().iter_rows())
        return {r: int(counts.get(r, 0)) for r in DROP_REASONS}


class MdpError(ValueError):
    pass


def _study_geometry(meta: DropMeta):
    sa = meta.study_approach
    u = np.asarray(sa["travel_direction"], dtype=float)
    u = u / np.hypot(*u)
    p1, p2 = (np.asarray(p, dtype=float) * FT_TO_M for p in sa["stop_line_ft"])
    w = p2 - p1
    den = u[0] * w[1] - u[1] * w[0]
    if abs(den) < 1e-9 * np.hypot(*w):
        raise MdpError(f"drop {meta.drop_id}: the travel direction {sa['travel_direction']} is parallel to the stop line")
    return u, p1, w, den


def _distance_expr(px: str, py: str, p1, w, den) -> pl.Expr:
    """Signed distance along the travel direction from point (px, py) to the stop line: positive before it."""
    return ((p1[0] - pl.col(px)) * w[1] - (p1[1] - pl.col(py)) * w[0]) / den


#: Raw rows in one bucket of vehicles: the builder holds one bucket's rows (and their rolling means,
#: differences and joins) at a time, so that its memory does not grow with the recording (issue #14).
BUCKET_ROWS = 1_000_000
#: The raw columns the build reads.
_RAW_COLUMNS = ("car_id", "frame", "t_s", "lane_id", "speed_mps", "course_deg", "head_x_m", "head_y_m",
                "tail_x_m", "tail_y_m")


def build_transitions(raw: pl.DataFrame | pl.LazyFrame | Path, signal: pl.DataFrame, meta: DropMeta,
                      cfg: MdpConfig = MdpConfig(), *, bucket_rows: int = BUCKET_ROWS,
                      scratch: Path | None = None) -> MdpBuild:
    """Transitions of one drop, validated by the `MdpTransitions` contract, and the accounting of every vehicle.

    `raw` is the drop's `RawTrajectories` table: in memory, lazy, or a parquet file. It is built in
    bounded memory: the vehicles are split into buckets of about `bucket_rows` raw rows (spilled to
    parquet under `scratch`, default a temporary folder); everything that follows one vehicle (the
    smoothed speed, its differences, its episode, its path) is computed bucket by bucket, and the
    leaders — the one relation between vehicles, within one frame and lane — frame range by frame
    range. Every value equals a build of the whole table at once."""
    geometry = _study_geometry(meta)
    step_frames = cfg.step_s * meta.fps
    if abs(step_frames - round(step_frames)) > 1e-6:
        raise MdpError(f"drop {meta.drop_id}: {cfg.step_s} s is not a whole number of frames at {meta.fps} fps")
    step_frames = int(round(step_frames))
    lazy = pl.scan_parquet(raw, glob=False) if isinstance(raw, (str, Path)) else raw.lazy()
    lazy = lazy.select(_RAW_COLUMNS)
    span = lazy.select(pl.len().alias("rows"), pl.col("t_s").min().alias("t_min"), pl.col("t_s").max().alias("t_max"),
                       pl.col("frame").min().alias("f_min"), pl.col("frame").max().alias("f_max")).collect().row(0, named=True)
    spat = _spat_timeline(signal, meta, (span["t_min"], span["t_max"]), cfg)
    buckets = max(1, math.ceil(span["rows"] / bucket_rows))
    with tempfile.TemporaryDirectory(prefix="ilsg-mdp-", dir=scratch) as tmp:
        tmp = Path(tmp)
        cars = _split_by_vehicle(lazy, buckets, tmp)
        # Frame ranges of about the same number of grid rows as a bucket: the leaders' unit of work.
        ranges = np.linspace(span["f_min"], span["f_max"] + 1, buckets + 1) if span["rows"] else np.array([0, 1])
        edges = [int(math.floor(x)) for x in ranges]
        vehicles = []
        for b in range(buckets):
            grid, found = _vehicle_pass(cars[b], meta, cfg, geometry, step_frames)
            for k in range(len(edges) - 1):
                grid.filter((pl.col("frame") >= edges[k]) & (pl.col("frame") < edges[k + 1])).write_parquet(
                    tmp / f"grid_{k}_{b}.parquet", compression="uncompressed")
            vehicles.append(found)
            del grid
        for k in range(len(edges) - 1):
            led = _leader_pass(pl.concat([pl.read_parquet(tmp / f"grid_{k}_{b}.parquet") for b in range(buckets)]), spat)
            for b in range(buckets):
                led.filter(pl.col("car_id") % buckets == b).write_parquet(tmp / f"led_{b}_{k}.parquet",
                                                                         compression="uncompressed")
        parts = [_episode_pass(pl.concat([pl.read_parquet(tmp / f"led_{b}_{k}.parquet") for k in range(len(edges) - 1)]),
                               vehicles[b], meta, cfg, step_frames) for b in range(buckets)]
    transitions = pl.concat([t for t, _ in parts]).sort("episode_id", "step")
    accounting = pl.concat([a for _, a in parts]).sort("car_id")
    return MdpBuild(MdpTransitions.validate(transitions), MdpAccounting.validate(accounting), spat, cfg)


def drop_transitions(drop_dir: Path, cfg: MdpConfig = MdpConfig(), *, scratch: Path | None = None):
    """A landing-format drop read, checked and built into transitions in bounded memory (`ilsg mdp`,
    `ilsg bench mdp`): trajectories.csv streamed piece by piece into a scratch parquet file of the
    columns the build reads, then built from there. Returns (the drop, its `MdpBuild`); raises
    DropError or MdpError, and leaves nothing behind either way."""
    from pipelines.drops.ingest import ParquetSink, read_drop

    with tempfile.TemporaryDirectory(prefix="ilsg-raw-", dir=scratch) as tmp:
        raw = Path(tmp) / "raw.parquet"
        sink = ParquetSink(raw, columns=_RAW_COLUMNS, compression="none")
        try:
            drop = read_drop(drop_dir, sink=sink)
        finally:
            sink.close()
        return drop, build_transitions(raw, drop.signal_timing, drop.meta, cfg, scratch=Path(tmp))


def _split_by_vehicle(lazy: pl.LazyFrame, buckets: int, tmp: Path) -> list[Path]:
    """The raw rows in `buckets` parquet files by carId (carId mod buckets), streamed batch by batch."""
    paths = [tmp / f"raw_{b}.parquet" for b in range(buckets)]
    if buckets == 1:
        lazy.sink_parquet(paths[0], compression="uncompressed")
        return paths
    writers: dict[int, pq.ParquetWriter] = {}
    try:
        for batch in lazy.with_columns((pl.col("car_id") % buckets).alias("_bucket")).collect_batches():
            for (b,), part in batch.partition_by("_bucket", as_dict=True, include_key=False).items():
                table = part.to_arrow()
                if b not in writers:
                    writers[b] = pq.ParquetWriter(paths[b], table.schema, compression="none")
                writers[b].write_table(table)
    finally:
        for w in writers.values():
            w.close()
    empty = pl.DataFrame(schema=lazy.collect_schema())
    for b, path in enumerate(paths):
        if b not in writers:
            empty.write_parquet(path)
    return paths


def _vehicle_pass(path: Path, meta: DropMeta, cfg: MdpConfig, geometry, step_frames: int):
    """One bucket of vehicles, every frame: the smoothed speed, the direction and study-lane flags, the
    per-vehicle verdicts (`cars`), and the 2 Hz grid with each sample's observed acceleration."""
    u, p1, w, den = geometry
    lanes = [int(x) for x in meta.study_approach["lanes"]]
    window = max(1, int(round(cfg.speed_smoothing_s * meta.fps)))
    travel_course = math.degrees(math.atan2(u[1], u[0]))
    cos_max = math.cos(math.radians(cfg.max_heading_deviation_deg))
    raw = pl.read_parquet(path)
    base = (
        raw.lazy()
        .select("car_id", "frame", "t_s", "lane_id", "speed_mps", "course_deg",
                _distance_expr("head_x_m", "head_y_m", p1, w, den).alias("d"),
                _distance_expr("tail_x_m", "tail_y_m", p1, w, den).alias("d_tail"))
        .sort("car_id", "frame")
        .with_columns(
            pl.col("speed_mps").rolling_mean(window, center=True, min_samples=1).over("car_id")
            .clip(lower_bound=0.0).alias("v"),  # the running sum leaves -1e-20 at a standstill
            ((pl.col("course_deg") - travel_course).radians().cos() > cos_max).alias("along"),
            (pl.col("lane_id").is_in(lanes) & (pl.col("d") > 0)).alias("on_study"),
        )
    )
    # Per vehicle, on every frame: is it ever on the study lanes, and then moving along the approach?
    cars = (
        base.group_by("car_id")
        .agg(pl.col("on_study").any().alias("on_study"),
             (pl.col("along").filter(pl.col("on_study")).mean() > 0.5).alias("along"))
        .collect()
    )
    grid = base.filter(pl.col("frame") % step_frames == 0).with_columns(
        (pl.col("frame").diff().over("car_id") == step_frames).fill_null(False).alias("has_prev"),
        (pl.col("frame").diff(-1).over("car_id") == -step_frames).fill_null(False).alias("has_next"),
    ).with_columns(
        # Observed acceleration at t: backward difference; a track's first sample looks forward.
        pl.when(pl.col("has_prev")).then(pl.col("v").diff().over("car_id") / cfg.step_s)
        .when(pl.col("has_next")).then(-pl.col("v").diff(-1).over("car_id") / cfg.step_s)
        .otherwise(0.0).alias("acc"),
    ).collect()
    return grid, {"cars": cars, "ids": raw.select(pl.col("car_id").unique())}


def _leader_pass(grid: pl.DataFrame, spat: SpatTimeline) -> pl.DataFrame:
    """The leader of every grid sample of a frame range, and the state's leader and SPaT features."""
    # The leader: nearest vehicle nearer the stop line in the same lane and frame. Lane 0 is the
    # intersection box, not a lane: vehicles there (crossing and turning traffic of every
    # direction) neither have nor are leaders. The rows come in the order a build of the whole
    # table sorts from (vehicle, frame).
    in_lane = pl.col("lane_id") != INTERSECTION_LANE_ID
    lead = {name: pl.when(in_lane).then(pl.col(src).shift(1).over("frame", "lane_id")).alias(name)
            for name, src in (("leader_id", "car_id"), ("lead_d_tail", "d_tail"), ("lead_v", "v"),
                              ("lead_acc", "acc"))}
    grid = grid.sort("car_id", "frame").sort("frame", "lane_id", "d").with_columns(*lead.values())
    has = grid["leader_id"].is_not_null().to_numpy()
    gap = (grid["d"] - grid["lead_d_tail"]).fill_null(0.0).to_numpy()
    dd, dv, da = F.leader_features(has, gap, grid["v"].to_numpy(), grid["lead_v"].fill_null(0.0).to_numpy(),
                                   grid["acc"].to_numpy(), grid["lead_acc"].fill_null(0.0).to_numpy())
    t_cur, t_next, p_cur = spat.at(grid["t_s"].to_numpy())
    return grid.with_columns(
        pl.Series("dd", dd), pl.Series("dv", dv), pl.Series("da", da),
        pl.Series("t_cur", t_cur), pl.Series("t_next", t_next), pl.Series("p_cur", p_cur),
    )


def _episode_pass(grid: pl.DataFrame, vehicles: dict, meta: DropMeta, cfg: MdpConfig, step_frames: int):
    """One bucket of vehicles: their episodes' transitions and their accounting."""
    cars = vehicles["cars"]
    grid = grid.sort("car_id", "frame")
    # Episodes: the last contiguous run of study-lane samples before the stop line.
    grid = grid.join(cars.select("car_id", pl.col("along").alias("car_along")), on="car_id", how="left")
    grid = grid.with_columns(
        (pl.col("on_study") & pl.col("car_along").fill_null(False)).alias("in_ep"),
    ).with_columns(
        ((pl.col("in_ep") != pl.col("in_ep").shift(1).over("car_id")) | ~pl.col("has_prev"))
        .fill_null(True).cum_sum().over("car_id").alias("run"),
    )
    last_run = grid.filter(pl.col("in_ep")).group_by("car_id").agg(pl.col("run").max().alias("ep_run"))
    nxt_cols = ["d", "v", "t_cur", "t_next", "p_cur", "dd", "dv", "da", "leader_id"]
    nxt = grid.select(pl.col("car_id"), (pl.col("frame") - step_frames).alias("frame"),
                      *[pl.col(c).alias(c + F.NEXT_SUFFIX) for c in nxt_cols])
    ep = (
        grid.join(last_run, on="car_id").filter(pl.col("in_ep") & (pl.col("run") == pl.col("ep_run")))
        .join(nxt, on=["car_id", "frame"], how="inner")
        .sort("car_id", "frame")
    )
    a = F.clip_action((ep["v_next"] - ep["v"]).to_numpy() / cfg.step_s)
    a_prev = F.clip_action(ep["acc"].to_numpy())
    jerk = (a - a_prev) / cfg.step_s
    has_next = ep["leader_id_next"].is_not_null().to_numpy()
    v_next = ep["v_next"].to_numpy()
    ttc = time_to_collision(has_next, ep["dd_next"].to_numpy(), v_next, v_next + ep["dv_next"].to_numpy())
    parts = reward_parts((ep["d"] - ep["d_next"]).to_numpy(), jerk, ttc, ep["v"].to_numpy(), cfg.reward)
    r = total_reward(parts, cfg.reward)
    ep = ep.with_columns(
        pl.Series("a", a), pl.Series("jerk", jerk),
        pl.Series("ttc", ttc).fill_nan(None),
        *[pl.Series(k, v) for k, v in parts.items()], pl.Series("r", r),
        pl.int_range(pl.len()).over("car_id").alias("step"),
        pl.concat_str(pl.lit(f"{meta.drop_id}/"), pl.col("car_id").cast(pl.String)).alias("episode_id"),
    ).with_columns(
        (pl.col("step") == pl.col("step").max().over("car_id")).alias("_last"),
    ).with_columns(
        (pl.col("_last") & (pl.col("d_next") <= 0)).alias("terminal"),
        (pl.col("_last") & (pl.col("d_next") > 0)).alias("truncated"),
    )
    # Path on the approach: from the first sample to the stop line (or to where the vehicle was last seen).
    paths = ep.group_by("car_id").agg(
        (pl.col("d").first() - pl.col("d_next").last().clip(lower_bound=0.0)).alias("path_m"),
        pl.len().alias("transitions"),
    )
    accounting = _account(vehicles["ids"], cars, paths, cfg, meta)
    kept = accounting.filter(pl.col("kept"))["car_id"]
    transitions = (
        ep.filter(pl.col("car_id").is_in(kept.implode()))
        .with_columns(pl.lit(meta.drop_id).alias("drop_id"), pl.col("leader_id").cast(pl.Int64),
                      pl.col("leader_id_next").cast(pl.Int64), pl.col("p_cur").cast(pl.Float64))
        .select(MdpTransitions.column_names())
    )
    return transitions, accounting


def _spat_timeline(signal: pl.DataFrame, meta: DropMeta, t_span: tuple[float, float], cfg: MdpConfig) -> SpatTimeline:
    group = meta.study_approach["signal_group"]
    rows = signal.filter(pl.col("signal_group") == group).sort("start_frame")
    if rows.height == 0:
        raise MdpError(f"drop {meta.drop_id}: the signal log has no interval of the study group {group!r}")
    span = (float(t_span[0]), float(t_span[1]) + cfg.step_s)
    site = get_site(meta.site)
    nominal = site.nominal_durations_s.get(group)
    return repair_timeline(rows["state"].to_list(), rows["start_s"].to_numpy(), rows["end_s"].to_numpy(), span,
                           fallback_s=nominal)


def _account(car_ids, cars, paths, cfg: MdpConfig, meta: DropMeta) -> pl.DataFrame:
    """One row per input vehicle: kept, or the first reason it was dropped."""
    all_cars = car_ids.join(cars, on="car_id", how="left")
    acc = all_cars.join(paths, on="car_id", how="left").with_columns(
        pl.when(~pl.col("on_study").fill_null(False)).then(pl.lit("not_on_study_lanes"))
        .when(~pl.col("along").fill_null(False)).then(pl.lit("wrong_direction"))
        .when(pl.col("transitions").is_null()).then(pl.lit("no_transition"))
        .when(pl.col("path_m") <= cfg.min_path_m).then(pl.lit("path_too_short"))
        .otherwise(pl.lit(None, dtype=pl.String)).alias("reason"),
    )
    return acc.select(
        pl.lit(meta.drop_id).alias("drop_id"), "car_id", pl.col("reason").is_null().alias("kept"), "reason",
        pl.col("path_m").fill_null(0.0), pl.col("transitions").fill_null(0).cast(pl.Int64),
    ).sort("car_id")


def assign_split(episode_ids: pl.Series, validation_share: float, seed: int) -> pl.Series:
    """'train' or 'validation' per episode, from a hash of (seed, episode id): stable across runs and drops."""
    def bucket(eid: str) -> str:
        h = int.from_bytes(hashlib.sha256(f"{seed}:{eid}".encode()).digest()[:8], "big") / 2**64
        return "validation" if h < validation_share else "train"
    split = {eid: bucket(eid) for eid in episode_ids.unique().to_list()}  # once per episode, not per row
    return episode_ids.replace_strict(split, return_dtype=pl.String)
