"""E1, the method comparison (paper §5.2): CRR — the champion — against BC, BCQ, TD3, MPC, GLOSA and
plain IDM at MPR 1, medium volume, every method over the same control zone; its report: ECDFs of
TTC, jerk and headway (Fig. 6), time–distance diagrams coloured by the signal (Fig. 7) and Table 4
with 95 % intervals over seeds beside the paper's values."""

from __future__ import annotations

from pathlib import Path

import polars as pl

from pipelines.evaluation import acceptance
from pipelines.evaluation.runs import scenario_grid
from pipelines.experiments.common import Experiment, Inputs, Outcome, finish, method_run, run_episodes
from pipelines.methods import LEARNED, METHODS
from pipelines.reports import parts, plots
from pipelines.reports.document import Builder, Experiment as Results, Section
from pipelines.reports.paper import PAPER_TEXT_CRR, PAPER_TEXT_RULE_BASED
from pipelines.reports.tables import fmt, fmt_ci, markdown_table, method_table
from pipelines.metrics import SHIELD_CUT_MPS2, TTC_CAP_S

NAME = "e1_methods"
#: Time–distance diagrams: how many vehicles of one lane, entering one after another, are drawn.
TRAJECTORY_VEHICLES = 12


def controllers(versions: dict[str, str]) -> dict[str, str]:
    """label → controller: registered versions for the learned methods, the baselines by name."""
    return {m: (f"policy:{versions[m]}" if m in LEARNED else m) for m in METHODS if m in versions or m not in LEARNED}


def run(inputs: Inputs) -> Outcome:
    versions = {**inputs.policies, "crr": inputs.champion}
    methods = controllers(versions)
    specs = scenario_grid(methods, [1.0], ["medium"], inputs.profile.eval_seeds, inputs.scenario())
    result = run_episodes(inputs, specs, "E1")
    return finish(inputs, NAME, {"mprs": [1.0], "volumes": ["medium"],
                                 "methods": {m: method_run(c, versions.get(m)) for m, c in methods.items()}}, result)


def report(exp_dir: Path, out_dir: Path, report_dir: Path | None = None) -> Section:
    """E1, the method comparison (paper §5.2): ECDFs (Fig. 6), time–distance diagrams (Fig. 7), Table 4."""
    exp = Results.open(exp_dir)
    b = Builder(exp.name, "E1 — method comparison (Fig. 6, Fig. 7, Table 4)", out_dir, report_dir, exp.gaps)
    b.text(parts.run_summary(exp))
    b.text("Every controlled vehicle (CAV) in the control zone at every 0.5 s step; the metrics are "
           "those of `pipelines/metrics.py`.")
    steps = exp.read("steps", ["method", "seed", "veh_id", "t_s", "lane", "d", "phase", "controlled", "shield_cut",
                               *parts.SAFETY],
                     where=pl.col("is_cav"))
    if steps is not None and steps.height:
        names = plots.ordered(steps["method"].unique().to_list())
        samples = parts.step_samples(steps, "method", names, b, "method")
        b.figure("ecdf", plots.ecdf_figure(samples, parts.SAFETY, "ECDFs of TTC, jerk and time headway (CAVs)",
                                           parts.ECDF_LABELS),
                 "Fig. 6 — empirical cumulative distributions of TTC, |jerk| and time headway per method, "
                 "all CAV steps of all seeds.", "ECDFs of TTC, jerk and time headway")
        traj, sig, seed = _sample_trajectories(steps, names)
        zone = (exp.run.get("control_zone") or {}).get("start_m")
        b.figure("trajectories", plots.time_distance_figure(traj, sig, f"Sampled trajectories (seed {seed})",
                                                            zone_start_m=zone),
                 f"Fig. 7 — time–distance diagrams: up to {TRAJECTORY_VEHICLES} CAVs of one lane entering one "
                 "after another (the same vehicles in every panel: the seed fixes the demand); each point is a "
                 "0.5 s step coloured by the signal state, so its spacing shows speed; the band at the stop "
                 "line is the signal, the dashed line the start of the control zone; a black cross marks a step "
                 f"where the safety law cut the controller's command by more than {SHIELD_CUT_MPS2:g} m/s² (the law, "
                 "not the controller, drove there).", "time–distance diagrams")
    elif steps is not None:
        b.gap("steps.parquet holds no CAV step: no ECDF and no trajectories")
    episodes = exp.read("episodes")
    if episodes is not None:
        table = method_table(episodes)
        ours = table.filter(pl.col("seeds") > 0)  # the paper's methods we did not run have no seeds
        b.table("method_table", table, _table4_markdown(table))
        if verdict := _drive_verdict(ours):
            b.text(verdict)
        if not ours.height:
            b.gap("episodes.parquet holds no CAV episode: Table 4 shows the paper's values only")
        parts.one_seed_note(ours, b, "Table 4")
        if steps is None:  # otherwise the step distributions have said it already
            for m in ours.filter(pl.col("ttc_mean").is_null())["method"].to_list():
                b.gap(f"method `{m}` has no ttc values in any episode: its TTC columns are empty")
    b.text(_table4_notes())
    return b.section()


def _sample_trajectories(steps: pl.DataFrame, names: list[str]) -> tuple[dict, dict, int]:
    """The same vehicles in every method's panel: the busiest lane's CAVs entering one after another."""
    seeds = [set(steps.filter(pl.col("method") == n)["seed"].unique().to_list()) for n in names]
    common = set.intersection(*seeds) if seeds else set()
    seed = min(common) if common else int(steps["seed"].min())
    ep = steps.filter(pl.col("seed") == seed)
    ref = ep.filter(pl.col("method") == next((n for n in names if n in ep["method"].unique().to_list()), names[0]))
    first = ref.sort("t_s").group_by("veh_id").agg(pl.col("t_s").first().alias("t0"), pl.col("lane").first())
    start = ref["t_s"].min() if ref.height else 0.0
    entering = first.filter(pl.col("t0") > start) if first.filter(pl.col("t0") > start).height else first
    ids: list[str] = []
    if entering.height:
        lane = entering["lane"].mode().sort()[0]
        ids = entering.filter(pl.col("lane") == lane).sort("t0").head(TRAJECTORY_VEHICLES)["veh_id"].to_list()
    traj, sig = {}, {}
    for n in names:
        mine = ep.filter(pl.col("method") == n)
        traj[n] = mine.filter(pl.col("veh_id").is_in(ids)).select(
            "veh_id", "t_s", "d", "phase", *[c for c in ("controlled", "shield_cut") if c in mine.columns])
        lo, hi = (traj[n]["t_s"].min(), traj[n]["t_s"].max()) if traj[n].height else (0.0, -1.0)
        sig[n] = mine.filter(pl.col("t_s").is_between(lo, hi)).select("t_s", "phase")
    return traj, sig, seed


_T4_COLUMNS = [("reached_line_share", "reached line", True), ("travel_time_mean", "zone travel time [s]", True),
               ("stopped_share", "stopped > 1 cycle", False), ("stops_mean", "stops / CAV", True),
               ("ood_share", "out of support", True), ("shield_share", "cut by the safety law", True),
               ("ttc_mean", "TTC mean [s]", True), ("ttc_std", "TTC std", False), ("ttc_cv", "TTC CV", False),
               ("jerk_mean", "jerk mean [m/s³]", True), ("jerk_std", "jerk std", False), ("jerk_cv", "jerk CV", False),
               ("time_headway_mean", "TH mean [s]", True), ("time_headway_std", "TH std", False),
               ("time_headway_cv", "TH CV", False), ("near_miss_2s", "near-miss TTC<2 s", True),
               ("near_miss_05s", "near-miss TTC<0.5 s", True), ("collisions", "collisions / episode", True)]
#: Shares shown as percentages.
_PERCENT = ("near_miss", "reached_line_share", "stopped_share", "ood_share", "shield_share", "_cap_share",
            "censored_share")


def _t4_format(m: str) -> tuple[int, bool]:
    """(digits, as percent) as the paper prints the column: CVs with 2 decimals, rates in %."""
    return (2, False) if m.endswith("_cv") else (3, any(p in m for p in _PERCENT))


def _table4_markdown(table: pl.DataFrame) -> str:
    header = ["method", "source", "seeds", *[h for _, h, _ in _T4_COLUMNS]]
    rows = []
    for r in table.iter_rows(named=True):
        if r["seeds"]:
            rows.append([f"**{r['method']}**", "ours", r["seeds"],
                         *[fmt_ci(r, m, *_t4_format(m)) if ci else fmt(r[m], *_t4_format(m)) for m, _, ci in _T4_COLUMNS]])
        if r.get("paper_ttc_mean") is not None:
            rows.append([r["method"], "paper", "–", *[fmt(r.get(f"paper_{m}"), *_t4_format(m)) for m, _, _ in _T4_COLUMNS]])
    return ("**Table 4 — ours (mean over seeds [95 % t-interval]) beside the paper's values.** "
            "The first six columns say whether a method drives at all, and on its own — read them first: a vehicle "
            "that stalls has no conflicts, so its safety columns look excellent, and one the safety law brakes for "
            "has the law's TTC, not its own. Intervals are shown for the means, "
            "rates, collisions and travel time; the CSV holds them for every column, with the near-miss rates "
            "over all steps, the shares the TTC cap touched and the vehicle-steps braking at 4.5 m/s² or harder "
            "(`emergency_braking`, per episode, and `emergency_braking_share`, of the vehicle-steps).\n\n" + markdown_table(header, rows))


def _drive_verdict(table: pl.DataFrame) -> str:
    """Whether each learned method in the table drives, and on its own, by `ilsg drive-check`'s
    criteria on the table's means over seeds; empty without IDM or a learned method to judge."""
    present = set(table["method"].to_list())
    if acceptance.REFERENCE not in present or not present & set(acceptance.LEARNED):
        return ""
    checks = {m: cs for m, cs in acceptance.drive_checks(table).items() if m in present}

    def value(c: dict) -> str:
        share = any(p in c["criterion"] for p in _PERCENT)
        return f"{fmt(c['value'], 3, share)} (limit {fmt(c['limit'], 3, share)})"

    good = [m for m, cs in checks.items() if all(c["passed"] for c in cs)]
    bad = [f"**{m} does not**: " + "; ".join(f"{c['criterion']} {value(c)}" for c in cs if not c["passed"])
           for m, cs in checks.items() if not all(c["passed"] for c in cs)]
    said = ([f"{', '.join(good)} {'drives' if len(good) == 1 else 'drive'}"] if good else []) + bad
    return ("**Do the learned policies drive, and on their own?** By `ilsg drive-check`'s criteria "
            "(`pipelines.evaluation.acceptance`, on this table's means over seeds): " + "; ".join(said) + "."
            + (" Where a policy fails, its safety columns are not its own result: those of vehicles that stall or "
               "creep, or the safety law's." if bad else ""))


def _table4_notes() -> str:
    return (
        "How to read Table 4: each seed's value is the mean over that seed's episodes of the per-episode "
        "metric (E1 runs one episode per seed); the table shows the mean over seeds and mean ± t(0.975, n−1)·s/√n "
        "over the n seeds (bounds empty with one seed; lower bounds clipped at 0, a share's upper bound at "
        "100 %). Standard deviations and CVs are within an episode, then averaged over seeds. Every metric is taken in the control zone. "
        "*Reached line*: of the CAVs that entered the zone after the warm-up early enough to cross it at free "
        "speed and wait out one signal cycle, the share that reached the stop line; *zone travel time*: the "
        "time in the zone of every CAV that entered it after the warm-up, a CAV still there at the end "
        "counting with its time so far; *stopped > 1 cycle*: the share that stood still longer than one "
        "cycle; *out of support*: the share of decisions with a feature outside the policy's training range "
        "(clipped into it; 0 for methods that were not learned); *stops / CAV*: times a CAV in the zone came to "
        "a standstill (v < 0.1 m/s) after moving; *cut by the safety law*: the share of the controller's decisions "
        f"whose acceleration the law v = min(a, a_IDM) lowered by more than {SHIELD_CUT_MPS2:g} m/s² for the leader or "
        "the signal (0 for IDM and GLOSA, which the law does not override). Near-miss rates are shares of the steps "
        f"where TTC is defined (closing on a leader), as the paper's Table 4 must be read; TTC above "
        f"{TTC_CAP_S:g} s counts as {TTC_CAP_S:g} s (`ttc_cap_share` in the CSV). The paper's values (its Table 4) come from its own network, "
        "demand and the real CitySim data, so they are a reference point, not a target. The paper's text "
        f"quotes other CRR figures than its table (mean TTC {PAPER_TEXT_CRR['ttc_mean']} s against "
        f"{PAPER_TEXT_RULE_BASED['ttc_mean']} s for the rule-based method, jerk {PAPER_TEXT_CRR['jerk_mean']} "
        f"against {PAPER_TEXT_RULE_BASED['jerk_mean']} m/s³, headway {PAPER_TEXT_CRR['time_headway_mean']} s); "
        "we show the table's.")


EXPERIMENT = Experiment(NAME, "E1 — method comparison (Fig. 6, Fig. 7, Table 4)", run, report)
