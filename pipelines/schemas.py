"""Pandera (polars) models of the lake's tables: the contracts every writer and reader checks."""

from __future__ import annotations

import polars as pl
import pandera.polars as pa


class RawTrajectories(pa.DataFrameModel):
    """One row per frame and tracked vehicle of a drop, in SI units, CitySim frame (y down)."""

    drop_id: str
    frame: int = pa.Field(ge=0)
    car_id: int
    t_s: float = pa.Field(ge=0)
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
    speed_mps: float = pa.Field(ge=0)
    heading_deg: float
    course_deg: float
    lane_id: int

    class Config:
        strict = True
        ordered = True
        coerce = False
        unique = ["frame", "car_id"]

    @pa.check(r"^(t_s|.*_m|speed_mps|heading_deg|course_deg)$", regex=True, name="finite")
    def _finite(cls, data: pa.PolarsData) -> pl.LazyFrame:
        return data.lazyframe.select(pl.col(data.key).is_finite())


class SignalTiming(pa.DataFrameModel):
    """One row per signal state interval of a signal group, frames inclusive."""

    drop_id: str
    signal_group: str
    state: str = pa.Field(isin=["G", "Y", "R"])
    start_frame: int = pa.Field(ge=0)
    end_frame: int = pa.Field(ge=0)
    start_s: float = pa.Field(ge=0)
    end_s: float = pa.Field(ge=0)

    class Config:
        strict = True
        ordered = True

    @pa.dataframe_check(name="start_not_after_end")
    def _ordered(cls, data: pa.PolarsData) -> pl.LazyFrame:
        return data.lazyframe.select(pl.col("start_frame") <= pl.col("end_frame"))
