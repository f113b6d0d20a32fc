"""E5, robustness at inference (paper §5.4.2): the champion under no fault, V2V loss, V2I loss (the
paper's), and sweeps of V2X delay, packet loss and sensor noise; its report: Table 5 with each
fault's change against no fault beside the paper's."""

from __future__ import annotations

from pathlib import Path

import polars as pl

from dataclasses import replace

from pipelines.evaluation.runs import EpisodeSpec
from pipelines.experiments.common import Experiment, Inputs, Outcome, finish, method_run, run_episodes
from pipelines.experiments.driving import law_driven_text, marked, not_driving, not_driving_text, reach_note
from pipelines.profiles import Profile
from pipelines.reports import parts, plots
from pipelines.reports.document import Builder, Experiment as Results, Section
from pipelines.reports.paper import PAPER_TABLE5
from pipelines.reports.tables import fmt, fmt_ci, markdown_table, robustness_table
from pipelines.simulation.faults import FaultConfig

NAME = "e5_robustness"


def faults(profile: Profile) -> dict[str, FaultConfig]:
    """No fault, the paper's V2V and V2I loss, and the profile's delay, packet-loss and noise sweeps."""
    out = [FaultConfig(), FaultConfig(v2v_loss=True), FaultConfig(v2i_loss=True)]
    out += [FaultConfig(delay_steps=k) for k in profile.delay_sweep]
    out += [FaultConfig(packet_loss=p) for p in profile.packet_loss_sweep]
    out += [FaultConfig(noise_std=s) for s in profile.noise_sweep]
    return {f.name: f for f in out}

def run(inputs: Inputs) -> Outcome:
    crr, base = inputs.champion, inputs.scenario()
    specs = [EpisodeSpec(f"policy:{crr}", replace(base, seed=s), fault, label="crr")
             for fault in faults(inputs.profile).values() for s in range(inputs.profile.eval_seeds)]
    result = run_episodes(inputs, specs, "E5")
    return finish(inputs, NAME, {"faults": {name: f.as_dict() for name, f in faults(inputs.profile).items()},
                                 "methods": {"crr": method_run(f"policy:{crr}", crr)}}, result)

_T5 = ["ttc_mean", "jerk_mean", "time_headway_mean"]


#: Why a policy can stall under V2I loss (README "Known gaps"; docs/measurements/lost_spat.py).
LOST_SPAT_NOTE = (
    "Why lost SPaT can stall a policy: the paper's defaults (t_cur = t_next = p_cur = 0) are, in this encoding "
    "(t_next the wait for the green, 0 during green), the state of a red's last instant — not green, the phase "
    "and the wait both ending now — and under the fault the state never moves on from it. What the policy "
    "learned for that instant it goes on doing: in the quick profile's data the drivers still moving brake "
    "there and those stopped wait for the green that comes a moment later. Its decisions count as out of support only because t_cur = 0 "
    "lies just below the data's smallest value; `docs/measurements/lost_spat.py` shows the data's and the "
    "champion's actions there.")


def report(exp_dir: Path, out_dir: Path, report_dir: Path | None = None) -> Section:
    """E5, robustness at inference (paper §5.4.2): the champion under faults against no fault (Table 5)."""
    exp = Results.open(exp_dir)
    b = Builder(exp.name, "E5 — robustness to communication and sensor faults (Table 5)", out_dir, report_dir, exp.gaps)
    b.text(parts.run_summary(exp))
    faults = exp.run.get("faults") or {}
    if faults:
        b.text("Faults: " + "; ".join(
            f"`{k}` = " + (", ".join(f"{fk} {fv}" for fk, fv in v.items() if fv not in (False, 0, 0.0, None)) or "none")
            for k, v in faults.items()) + ".")
    episodes = exp.read("episodes")
    if episodes is None:
        return b.section()
    table = robustness_table(episodes)
    stalled = not_driving(table, "fault", "none", by=["method"])
    has_baseline = table.filter(pl.col("fault") == "none").height > 0
    if not has_baseline:
        b.gap("no fault-free (`none`) episodes: no relative change can be computed, so no figure")
    degraded = table.filter(pl.col("fault") != "none")
    if degraded.height and has_baseline:
        several = table["method"].n_unique() > 1
        labels = [f"{r['method']}: {r['fault']}" if several else r["fault"] for r in degraded.iter_rows(named=True)]
        ours = {(lab, m): (r[f"{m}_change"], r[f"{m}_change_lo"], r[f"{m}_change_hi"])
                for lab, r in zip(labels, degraded.iter_rows(named=True)) for m in _T5}
        paper = {(lab, m): r.get(f"paper_{m}_change") for lab, r in zip(labels, degraded.iter_rows(named=True)) for m in _T5}
        marks = {lab: reach_note(r) for lab, r in zip(labels, degraded.iter_rows(named=True))
                 if (r["method"], r["fault"]) in stalled}
        b.figure("robustness", plots.change_bars(labels, _T5, ours, paper,
                                                 "Change of the CAV metrics under faults against no fault", marks),
                 "Relative change of mean TTC, |jerk| and time headway under each fault, against the same policy "
                 "without fault on the same seeds (mean of the per-seed changes, 95 % t-interval); diamonds: the "
                 "paper's Table 5 (V2I loss = 'CRR without SPaT', V2V loss = 'CRR without V2V')."
                 + (" Pale, hatched bars under a red label: the policy does not drive under that fault (its CAVs do "
                    "not reach the line, or creep), so its changes are those of vehicles standing still, not a gain."
                    if marks else ""), "change under faults")
    elif not degraded.height:
        b.gap("no episode with a fault: nothing to compare")
    if stalled:
        b.text(not_driving_text(table, "fault", "none", stalled, by=["method"], what="under ",
                                reference_label="without fault", against="the same policy without fault"))
        if any((faults.get(fault) or {}).get("v2i_loss") for _, fault in stalled):
            b.text(LOST_SPAT_NOTE)
    if law := law_driven_text(table, "fault", "none", stalled, by=["method"], what="under ",
                              reference_label="without fault"):
        b.text(law)
    rows = []
    for r in table.iter_rows(named=True):
        rows.append([r["method"], marked(r["fault"], (r["method"], r["fault"]) in stalled), "ours", r["seeds"], *parts.driving_cells(r),
                     *[f"{fmt_ci(r, m)} ({parts.signed_pct(r.get(f'{m}_change'))})" for m in _T5],
                     fmt_ci(r, "near_miss_2s", 3, True), fmt_ci(r, "collisions", 2)])
        if r.get("paper_ttc_mean") is not None:
            rows.append([r["method"], r["fault"], f"paper: {r['paper_scenario']}", "–", *["–"] * len(parts.DRIVING_HEADER),
                         *[f"{fmt(r[f'paper_{m}'])} ({parts.signed_pct(r[f'paper_{m}_change'])})" for m in _T5], "–", "–"])
    b.table("robustness_table", table, "**Table 5 — ours (mean over seeds [95 % t-interval], change against no fault) beside "
            "the paper's.**\n\n" + markdown_table(
                ["method", "fault", "source", "seeds", *parts.DRIVING_HEADER, "mean TTC [s]", "mean jerk [m/s³]", "mean TH [s]",
                 "near-miss TTC<2 s", "collisions / episode"], rows))
    parts.one_seed_note(table.with_columns(pl.format("{} / {}", "method", "fault").alias("method")), b, "E5")
    missing = [f for f in PAPER_TABLE5 if f not in table["fault"].to_list()]
    if missing:
        b.gap(f"the paper's scenarios not run here: {', '.join(missing)}")
    return b.section()


EXPERIMENT = Experiment(NAME, "E5 — robustness to communication and sensor faults (Table 5)", run, report)
