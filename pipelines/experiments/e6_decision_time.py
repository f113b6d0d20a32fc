"""E6, decision time (paper §5.2.1 and §6): the champion CRR against the MPC, one decision at a time
(as a vehicle would ask) over states sampled from the dataset's validation split; its report: the
distribution of the time per decision beside the paper's 9.7 ms and 39.9 ms."""

from __future__ import annotations

from pathlib import Path

import polars as pl

import time

import numpy as np

from pipelines import features as F
from pipelines.experiments.common import Experiment, Inputs, Outcome, finish, method_run
from pipelines.reports import parts, plots
from pipelines.reports.document import Builder, Experiment as Results, Section
from pipelines.reports.paper import PAPER_DECISION_TIME_MS
from pipelines.reports.tables import fmt, fmt_ci, markdown_table
from pipelines.simulation.controllers import make_controller
from pipelines.stats import t_quantile_975

NAME = "e6_decision_time"


def sample_states(inputs: Inputs) -> np.ndarray:
    """The profile's number of states drawn from the validation split (all transitions if it is empty)."""
    ds = inputs.dataset
    pool = ds.transitions.filter(pl.col("split") == "validation")
    pool = pool if pool.height else ds.transitions
    idx = np.random.default_rng(0).integers(0, pool.height, inputs.profile.decision_samples)
    return pool.select(F.STATE_NAMES).to_numpy()[idx].astype(np.float64)


def time_decisions(method_controllers: dict[str, object], states: np.ndarray) -> pl.DataFrame:
    """Wall time of each decision, one state at a time as a vehicle would ask (batch of one)."""
    rows = []
    for label, ctl in method_controllers.items():
        ctl.reset(0)
        ids = ["veh0"]
        ctl.act(states[:1], ids)  # warm-up: the first QP builds its solver, the first policy call allocates
        for k, s in enumerate(states):
            t0 = time.perf_counter()
            ctl.act(s[None, :], ids)
            rows.append({"method": label, "decision": k, "time_ms": (time.perf_counter() - t0) * 1e3})
    return pl.DataFrame(rows, schema={"method": pl.String, "decision": pl.Int64, "time_ms": pl.Float64})

def run(inputs: Inputs) -> Outcome:
    states = sample_states(inputs)
    methods = {"crr": f"policy:{inputs.champion}", "mpc": "mpc"}
    inputs.log(f"E6: {len(states):,} decisions per method")
    times = time_decisions({m: make_controller(c, inputs.root) for m, c in methods.items()}, states)
    for r in times.group_by("method").agg(pl.col("time_ms").mean().alias("mean"),
                                          pl.col("time_ms").quantile(0.95).alias("p95")).sort("method").iter_rows(named=True):
        inputs.log(f"E6 {r['method']}: mean {r['mean']:.3f} ms, p95 {r['p95']:.3f} ms")
    versions = {"crr": inputs.champion, "mpc": None}
    return finish(inputs, NAME, {"decisions": int(len(states)), "dataset_id": inputs.dataset.dataset_id,
                                 "scenario": None, "seeds": None,
                                 "methods": {m: method_run(c, versions[m]) for m, c in methods.items()}},
                  tables={"decision_times": times})

def report(exp_dir: Path, out_dir: Path, report_dir: Path | None = None) -> Section:
    """E6, decision time (paper §5.2.1): time per decision of CRR vs MPC over sampled decisions."""
    exp = Results.open(exp_dir)
    b = Builder(exp.name, "E6 — decision time", out_dir, report_dir, exp.gaps)
    b.text(parts.run_summary(exp))
    dt = exp.read("decision_times", ["method", "decision", "time_ms"])
    if dt is None or dt.height == 0:
        if dt is not None:
            b.gap("decision_times.parquet is empty")
        return b.section()
    names = plots.ordered(dt["method"].unique().to_list())
    samples = {n: dt.filter(pl.col("method") == n)["time_ms"].cast(pl.Float64).drop_nulls().to_numpy() for n in names}
    b.figure("decision_time", plots.decision_time_figure(samples, PAPER_DECISION_TIME_MS, "Time per decision"),
             "Cumulative distribution of the time per decision (log scale); dashed: the paper's mean "
             f"(CRR {PAPER_DECISION_TIME_MS['crr']:g} ms, MPC {PAPER_DECISION_TIME_MS['mpc']:g} ms).", "decision time ECDF")
    rows_df = []
    for n in names:
        v = samples[n]
        mean = float(v.mean()) if v.size else None
        half = (t_quantile_975(v.size - 1) * float(v.std(ddof=1)) / np.sqrt(v.size)) if v.size >= 2 else None
        rows_df.append({"method": n, "decisions": int(v.size), "time_ms_mean": mean,
                        "time_ms_mean_lo": None if half is None else mean - half,
                        "time_ms_mean_hi": None if half is None else mean + half,
                        "time_ms_median": float(np.median(v)) if v.size else None,
                        "time_ms_p95": float(np.quantile(v, 0.95)) if v.size else None,
                        "time_ms_max": float(v.max()) if v.size else None,
                        "paper_time_ms_mean": PAPER_DECISION_TIME_MS.get(n)})
    table = pl.DataFrame(rows_df, schema_overrides={k: pl.Float64 for k in rows_df[0] if k not in ("method", "decisions")})
    crr = table.filter(pl.col("method") == "crr")["time_ms_mean"]
    table = table.with_columns((pl.col("time_ms_mean") / (crr[0] if crr.len() and crr[0] else None)).alias("ratio_to_crr"))
    if "crr" not in names:
        b.gap("no `crr` decisions: no ratio to CRR")
    rows = [[r["method"], f"{r['decisions']:,}", fmt_ci(r, "time_ms_mean", 3), fmt(r["time_ms_median"], 3),
             fmt(r["time_ms_p95"], 3), fmt(r["time_ms_max"], 3), fmt(r["ratio_to_crr"], 2),
             fmt(r["paper_time_ms_mean"], 1)] for r in table.iter_rows(named=True)]
    paper = PAPER_DECISION_TIME_MS
    b.table("decision_time", table, f"**Time per decision [ms]** (the interval is over decisions; the paper: CRR "
            f"{paper['crr'] / 1e3:g} s, MPC {paper['mpc'] / 1e3:g} s, about {paper['mpc'] / paper['crr']:.0f} times "
            "longer).\n\n" + markdown_table(
                ["method", "decisions", "mean [95 % CI]", "median", "95th pct", "max", "× CRR", "paper mean"], rows))
    return b.section()


EXPERIMENT = Experiment(NAME, "E6 — decision time", run, report)
