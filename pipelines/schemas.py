"""Pandera (polars) models of the lake's tables: the contracts every writer and reader checks."""

from __future__ import annotations

import polars as pl
import pandera.polars as pa

from pipelines import citysim
from pipelines import features as F

#: The drop contract's plausibility bounds (`pipelines.citysim`) in the lake's units.
MAX_SPEED_MPS = citysim.MAX_SPEED_MPH * citysim.MPH_TO_MPS
MAX_ANGLE = citysim.MAX_ABS_ANGLE_DEG


class RawTrajectories(pa.DataFrameModel):
    """One row per frame and tracked vehicle of a drop, in SI units, CitySim frame (y down)."""

    drop_id: str
    frame: int = pa.Field(ge=0)
    car_id: int
    t_s: float = pa.Field(ge=0, le=citysim.MAX_RECORDING_S)
    center_x_m: float
    center_y_m: float
    head_x_m: float
    head_y_m: float
    tail_x_m: float
    tail_y_m: float
    bbox1_x_m: float
    bbox1_y_m: float
    bbox2_x_m: float
    bbox2_y_m: float
    bbox3_x_m: float
    bbox3_y_m: float
    bbox4_x_m: float
    bbox4_y_m: float
    speed_mps: float = pa.Field(ge=0, le=MAX_SPEED_MPS)
    heading_deg: float = pa.Field(ge=-MAX_ANGLE, le=MAX_ANGLE)
    course_deg: float = pa.Field(ge=-MAX_ANGLE, le=MAX_ANGLE)
    lane_id: int

    class Config:
        strict = True
        ordered = True
        coerce = False
        unique = ["frame", "car_id"]

    @pa.check(r"^(t_s|.*_m|speed_mps|heading_deg|course_deg)$", regex=True, name="finite")
    def _finite(cls, data: pa.PolarsData) -> pl.LazyFrame:
        return data.lazyframe.select(pl.col(data.key).is_finite())

    # A track's rows come in the order of its frames: a frame that goes back is a swapped or
    # shuffled row (the distance to the stop line would go back and forth).
    @pa.dataframe_check(name="frames_increase_within_a_track")
    def _monotonic(cls, data: pa.PolarsData) -> pl.LazyFrame:
        return data.lazyframe.select((pl.col("frame").diff().over("car_id") > 0).fill_null(True))


class SignalTiming(pa.DataFrameModel):
    """One row per signal state interval of a signal group, frames inclusive."""

    drop_id: str
    signal_group: str
    state: str = pa.Field(isin=["G", "Y", "R"])
    start_frame: int = pa.Field(ge=0)
    end_frame: int = pa.Field(ge=0)
    start_s: float = pa.Field(ge=0, le=citysim.MAX_RECORDING_S)
    end_s: float = pa.Field(ge=0, le=citysim.MAX_RECORDING_S)

    class Config:
        strict = True
        ordered = True

    @pa.dataframe_check(name="start_not_after_end")
    def _ordered(cls, data: pa.PolarsData) -> pl.LazyFrame:
        return data.lazyframe.select(pl.col("start_frame") <= pl.col("end_frame"))


_FINITE = r"^(t_s|d|v|t_cur|t_next|p_cur|dd|dv|da|a|jerk|r_e|r_u|r_s|r_slow|r|.*_next)$"


class MdpTransitions(pa.DataFrameModel):
    """One row per 0.5 s step of one vehicle on the study approach: (s, a, r, s', terminal, truncated).

    State columns follow `pipelines.features.STATE`; `*_next` is s'. `ttc` (s, at t+1) is null
    where ego is not closing on a leader; `leader_id` is null where there is no leader.
    """

    drop_id: str
    episode_id: str
    car_id: int
    step: int = pa.Field(ge=0)
    t_s: float = pa.Field(ge=0)
    lane_id: int
    d: float
    v: float = pa.Field(ge=0)
    t_cur: float = pa.Field(ge=0)
    t_next: float = pa.Field(ge=0)
    p_cur: float = pa.Field(isin=[0.0, 1.0])
    dd: float
    dv: float
    da: float
    leader_id: int = pa.Field(nullable=True)
    a: float = pa.Field(ge=F.ACTION_LOW, le=F.ACTION_HIGH)
    jerk: float
    ttc: float = pa.Field(nullable=True)
    r_e: float
    r_u: float = pa.Field(le=0)
    r_s: float = pa.Field(le=0)
    r_slow: float = pa.Field(le=0)
    r: float
    d_next: float
    v_next: float = pa.Field(ge=0)
    t_cur_next: float = pa.Field(ge=0)
    t_next_next: float = pa.Field(ge=0)
    p_cur_next: float = pa.Field(isin=[0.0, 1.0])
    dd_next: float
    dv_next: float
    da_next: float
    leader_id_next: int = pa.Field(nullable=True)
    terminal: bool
    truncated: bool

    class Config:
        strict = True
        ordered = True
        unique = ["episode_id", "step"]

    @classmethod
    def column_names(cls) -> list[str]:
        return list(cls.to_schema().columns)

    # NaN is already refused as a null by pandera; this also refuses infinities.
    @pa.check(_FINITE, regex=True, name="finite")
    def _finite(cls, data: pa.PolarsData) -> pl.LazyFrame:
        return data.lazyframe.select(pl.col(data.key).is_finite())

    @pa.check("ttc", name="ttc_finite_or_null")
    def _ttc(cls, data: pa.PolarsData) -> pl.LazyFrame:
        return data.lazyframe.select(pl.col("ttc").is_null() | pl.col("ttc").is_finite())

    @pa.dataframe_check(name="t_next_zero_exactly_when_green")
    def _green(cls, data: pa.PolarsData) -> pl.LazyFrame:
        return data.lazyframe.select(((pl.col("t_next") == 0) == (pl.col("p_cur") == 1))
                                     & ((pl.col("t_next_next") == 0) == (pl.col("p_cur_next") == 1)))

    @pa.dataframe_check(name="leader_defaults_exactly_without_leader")
    def _leader(cls, data: pa.PolarsData) -> pl.LazyFrame:
        def defaults(sfx: str) -> pl.Expr:
            return (pl.col("dd" + sfx) == 1000.0) & (pl.col("dv" + sfx) == 0.0) & (pl.col("da" + sfx) == 0.0)
        return data.lazyframe.select((pl.col("leader_id").is_null() == defaults(""))
                                     & (pl.col("leader_id_next").is_null() == defaults("_next")))

    @pa.dataframe_check(name="steps_contiguous_from_zero")
    def _contiguous(cls, data: pa.PolarsData) -> pl.LazyFrame:
        return data.lazyframe.select((pl.col("step").min().over("episode_id") == 0)
                                     & (pl.col("step").max().over("episode_id") + 1 == pl.len().over("episode_id")))

    @pa.dataframe_check(name="episode_ends_once")
    def _ends(cls, data: pa.PolarsData) -> pl.LazyFrame:
        last = pl.col("step") == pl.col("step").max().over("episode_id")
        return data.lazyframe.select(~(pl.col("terminal") & pl.col("truncated"))
                                     & ((pl.col("terminal") | pl.col("truncated")) == last))


class MdpAccounting(pa.DataFrameModel):
    """One row per input vehicle of a drop: kept as an episode, or dropped with a reason."""

    drop_id: str
    car_id: int = pa.Field(unique=True)
    kept: bool
    reason: str = pa.Field(nullable=True, isin=["not_on_study_lanes", "wrong_direction", "no_transition",
                                                "path_too_short"])
    path_m: float
    transitions: int = pa.Field(ge=0)

    class Config:
        strict = True
        ordered = True

    @pa.dataframe_check(name="reason_exactly_when_dropped")
    def _reason(cls, data: pa.PolarsData) -> pl.LazyFrame:
        return data.lazyframe.select(pl.col("kept") == pl.col("reason").is_null())


# --- evaluation (pipelines/evaluation/runs.py writes them; the warehouse DDL is checked against them) ---------

class _EpisodeKeys(pa.DataFrameModel):
    """The keys of one evaluated episode (`metrics.KEYS`)."""

    eval_id: str
    method: str
    mpr: float = pa.Field(ge=0, le=1)
    volume: str
    seed: int
    variant: str
    fault: str


class EvaluationSteps(_EpisodeKeys):
    """One row per vehicle-step in the control zone after the warm-up (`pipelines.simulation.harness`)."""

    veh_id: str
    is_cav: bool
    t_s: float
    lane: int
    d: float
    v: float = pa.Field(ge=0)
    a: float
    jerk: float = pa.Field(nullable=True)
    gap: float = pa.Field(nullable=True)
    ttc: float = pa.Field(nullable=True, ge=0)
    time_headway: float = pa.Field(nullable=True, ge=0)
    phase: str = pa.Field(isin=["G", "Y", "R"])
    leader_id: str = pa.Field(nullable=True)
    controlled: bool
    ood: bool
    #: m/s² the safety law took off the controller's acceleration for the leader or the signal
    #: (`harness.shield_cut`); 0 where it took nothing or no controller decided.
    shield_cut: float = pa.Field(ge=0)

    class Config:
        strict = True


class EvaluationVehicles(_EpisodeKeys):
    """One row per vehicle the demand sent onto the study approach, per episode (`harness.VEHICLE_COLUMNS`)."""

    veh_id: str
    is_cav: bool
    depart_s: float = pa.Field(ge=0)
    inserted_s: float = pa.Field(nullable=True)
    zone_s: float = pa.Field(nullable=True)
    line_s: float = pa.Field(nullable=True)

    class Config:
        strict = True


class _Metrics(pa.DataFrameModel):
    """What `metrics.summarize` gives per group (the definitions are the metrics module's)."""

    is_cav: bool
    vehicle_steps: pl.UInt32
    vehicles: pl.UInt32
    entered: pl.UInt32 = pa.Field(nullable=True)
    eligible: pl.UInt32 = pa.Field(nullable=True)
    reached: pl.UInt32 = pa.Field(nullable=True)
    reached_line_share: float = pa.Field(nullable=True, ge=0, le=1)
    stopped_share: float = pa.Field(nullable=True, ge=0, le=1)
    travel_time_mean: float = pa.Field(nullable=True, ge=0)
    travel_time_censored_share: float = pa.Field(nullable=True, ge=0, le=1)
    stops_mean: float = pa.Field(nullable=True, ge=0)
    ttc_mean: float = pa.Field(nullable=True)
    ttc_std: float = pa.Field(nullable=True)
    ttc_cv: float = pa.Field(nullable=True)
    ttc_cap_share: float = pa.Field(nullable=True, ge=0, le=1)
    jerk_mean: float = pa.Field(nullable=True)
    jerk_std: float = pa.Field(nullable=True)
    jerk_cv: float = pa.Field(nullable=True)
    time_headway_mean: float = pa.Field(nullable=True)
    time_headway_std: float = pa.Field(nullable=True)
    time_headway_cv: float = pa.Field(nullable=True)
    time_headway_cap_share: float = pa.Field(nullable=True, ge=0, le=1)
    near_miss_2s: float = pa.Field(nullable=True, ge=0, le=1)
    near_miss_2s_all_steps: float = pa.Field(nullable=True, ge=0, le=1)
    near_miss_05s: float = pa.Field(nullable=True, ge=0, le=1)
    near_miss_05s_all_steps: float = pa.Field(nullable=True, ge=0, le=1)
    emergency_braking: pl.UInt32 = pa.Field(nullable=True)
    emergency_braking_share: float = pa.Field(nullable=True, ge=0, le=1)
    ood_share: float = pa.Field(ge=0, le=1)
    shield_share: float = pa.Field(ge=0, le=1)
    throughput_veh_per_h: float = pa.Field(nullable=True, ge=0)
    collisions: pl.UInt32
    decisions_per_s: float = pa.Field(nullable=True)
    ms_per_decision: float = pa.Field(nullable=True)


class EvaluationEpisodes(_EpisodeKeys, _Metrics):
    """The metrics per episode and vehicle class (episodes.parquet)."""

    class Config:
        strict = True


class EvaluationSummary(_Metrics):
    """The metrics per (method, scenario, vehicle class) over its episodes (summary.parquet)."""

    method: str
    mpr: float = pa.Field(ge=0, le=1)
    volume: str
    variant: str
    fault: str

    class Config:
        strict = True


class EvaluationDecisions(_EpisodeKeys):
    """Per episode: the controller, its decisions and time, the episode's window and control zone."""

    controller: str
    decisions: int = pa.Field(ge=0)
    decision_time_s: float = pa.Field(ge=0)
    wall_s: float = pa.Field(ge=0)
    sim_s: float = pa.Field(gt=0)
    evaluated_s: float = pa.Field(gt=0)
    warmup_s: float = pa.Field(ge=0)
    duration_s: float = pa.Field(gt=0)
    step_s: float = pa.Field(gt=0)
    zone_start_m: float = pa.Field(gt=0)
    approach_length_m: float = pa.Field(gt=0)
    free_speed_mps: float = pa.Field(gt=0)
    cycle_s: float = pa.Field(gt=0)

    class Config:
        strict = True


class EvaluationCollisions(_EpisodeKeys):
    """SUMO's collision events of an episode."""

    t_s: float
    collider: str
    victim: str
    type: str
    lane: str

    class Config:
        strict = True


#: Each evaluation table (its parquet file's name) and its model.
EVALUATION_TABLES: dict[str, type[pa.DataFrameModel]] = {
    "steps": EvaluationSteps, "vehicles": EvaluationVehicles, "episodes": EvaluationEpisodes,
    "summary": EvaluationSummary, "decisions": EvaluationDecisions, "collisions": EvaluationCollisions,
}
