"""Reports from small real SUMO evaluations: every figure a valid PNG, every link resolving,
Tables 4 and 5 with their intervals and the paper's values, thin inputs stated, not fatal."""

from __future__ import annotations

import json
import re
from dataclasses import replace
from pathlib import Path

import numpy as np
import polars as pl
import pytest
from PIL import Image

from pipelines.evaluation.runs import EvaluationResult, evaluate, scenario_grid, write_evaluation
from pipelines.experiments import (e1_methods, e2_mixed_traffic, e3_ablations, e4_reward_weights, e5_robustness,
                                   e6_decision_time)
from pipelines.reports import (PAPER_TABLE4, PAPER_TABLE5, TABLE4_METRICS, method_table, report_training,
                               robustness_table, t_quantile_975, write_report)

report_e1, report_e2, report_e3 = e1_methods.report, e2_mixed_traffic.report, e3_ablations.report
report_e4, report_e5, report_e6 = e4_reward_weights.report, e5_robustness.report, e6_decision_time.report
from pipelines.simulation.scenario import ScenarioConfig

SCN = ScenarioConfig(volume="medium", mpr=1.0, duration_s=170.0, warmup_s=30.0)
#: Stand-ins that need no trained model, under the labels the experiments use.
E1_METHODS = {"crr": "constant:0.5", "bc": "glosa", "idm": "idm"}
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_LINK = re.compile(r"!?\[[^\]]*\]\(([^)]+)\)")


def relabel(res: EvaluationResult, column: str, mapping: dict[str, str], **fixed) -> EvaluationResult:
    """The same runs under other experiment labels (e.g. methods as ablation variants)."""
    def f(df: pl.DataFrame) -> pl.DataFrame:
        return df.with_columns(pl.col("method").replace_strict(mapping).alias(column),
                               *[pl.lit(v).alias(k) for k, v in fixed.items()])
    return res.map(f)


def write_experiment(base: Path, name: str, res: EvaluationResult, **run) -> Path:
    out = base / name
    write_evaluation(out, res)
    (out / "run.json").write_text(json.dumps({"experiment": name, "profile": "smoke", "code_version": "test",
                                              "created_utc": "2025-01-01T00:00:00+00:00",
                                              "scenario": SCN.as_dict(), **run}))
    return out


def cards() -> list[dict]:
    rng = np.random.default_rng(0)
    evaluation = [{"epoch": e, "step": 200 * (e + 1), "member": m, "seed": m, "return": -50 + 10 * e + rng.normal(),
                   "ttc_mean": 5 + e + rng.normal(), "jerk_mean": 1.0 / (e + 1) + 0.1 * rng.random()}
                  for e in range(5) for m in range(3)]
    losses = [{"step": s, "critic_loss": 10.0 / s, "actor_loss": 1.0 + 1.0 / s} for s in range(1, 1001, 50)]
    return [
        {"algorithm": "crr", "version": "crr-v1", "training_curve": losses, "evaluation_curve": evaluation},
        {"algorithm": "bc", "version": "bc-v1", "training_curve": [{"step": s, "loss": 1.0 / s} for s in range(1, 500, 50)],
         "evaluation_curve": [r for r in evaluation if r["member"] == 0]},
        {"algorithm": "bc", "version": "bc-v2", "training_curve": []},
    ]


@pytest.fixture(scope="module")
def experiments(session_root, tmp_path_factory) -> dict[str, Path]:
    """E1 from three stand-in methods × 2 seeds, E2 from MPR × volume × 2 seeds (both real SUMO);
    E3–E5 the E1 runs under ablation, weight and fault labels; E6 sampled decision times."""
    base = tmp_path_factory.mktemp("experiments")
    e1 = evaluate(scenario_grid(E1_METHODS, [1.0], ["medium"], 2, SCN), session_root)
    e2 = evaluate(scenario_grid({"crr": "constant:0.5"}, [0.0, 0.5, 1.0], ["low", "medium"], 2,
                                replace(SCN, duration_s=150.0)), session_root)
    methods = {k: {"controller": v, "model_version": None} for k, v in E1_METHODS.items()}
    out = {
        "e1": write_experiment(base, "e1_methods", e1, seeds=2, methods=methods),
        "e2": write_experiment(base, "e2_mixed_traffic", e2, seeds=2, methods={"crr": methods["crr"]}),
        "e3": write_experiment(base, "e3_ablations", relabel(e1, "variant", {"crr": "full", "bc": "spat_minus",
                                                                             "idm": "jerk_minus"}, method="crr"),
                               seeds=2, variants={v: {"mdp_variant": v, "w1": 1, "w2": 1, "w3": 1,
                                                      "model_version": f"crr-{v}"}
                                                  for v in ("full", "spat_minus", "jerk_minus")},
                               train_steps=20_000, champion_steps=50_000),
        "e4": write_experiment(base, "e4_reward_weights", relabel(e1, "variant", {"crr": "w1_1_w2_1", "bc": "w1_2_w2_1",
                                                                                 "idm": "w1_1_w2_2"}, method="crr"),
                               seeds=2, variants={"w1_1_w2_1": {"weight1": 1, "weight2": 1}, "w1_2_w2_1": {"weight1": 2, "weight2": 1},
                                                  "w1_1_w2_2": {"weight1": 1, "weight2": 2}}),
        "e5": write_experiment(base, "e5_robustness", relabel(e1, "fault", {"crr": "none", "bc": "v2v_loss",
                                                                           "idm": "v2i_loss"}, method="crr"),
                               seeds=2, faults={"none": {}, "v2v_loss": {"v2v_loss": True}, "v2i_loss": {"v2i_loss": True}}),
    }
    e6 = base / "e6_decision_time"
    e6.mkdir()
    rng = np.random.default_rng(1)
    pl.DataFrame({"method": ["crr"] * 300 + ["mpc"] * 300, "decision": list(range(300)) * 2,
                  "time_ms": np.concatenate([rng.lognormal(0.0, 0.3, 300), rng.lognormal(1.4, 0.3, 300)])}
                 ).write_parquet(e6 / "decision_times.parquet")
    (e6 / "run.json").write_text(json.dumps({"experiment": "e6_decision_time", "profile": "smoke"}))
    out["e6"] = e6
    return out


@pytest.fixture(scope="module")
def sections(experiments, tmp_path_factory):
    out = tmp_path_factory.mktemp("reports")
    made = {key: fn(experiments[key], out / experiments[key].name)
            for key, fn in [("e1", report_e1), ("e2", report_e2), ("e3", report_e3), ("e4", report_e4),
                            ("e5", report_e5), ("e6", report_e6)]}
    made["training"] = report_training(cards(), out / "training")
    return out, made


def assert_png(path: Path) -> None:
    assert path.exists(), path
    assert path.read_bytes()[:8] == PNG_SIGNATURE, path
    with Image.open(path) as im:
        im.verify()
    with Image.open(path) as im:
        assert im.format == "PNG" and im.size[0] > 300 and im.size[1] > 200, (path, im.size)


def assert_links_resolve(markdown: str, base: Path) -> list[Path]:
    targets = [m for m in _LINK.findall(markdown) if not m.startswith(("#", "data:", "http"))]
    for t in targets:
        assert (base / t).exists(), f"link {t} does not resolve under {base}"
    return [base / t for t in targets]


EXPECTED_FIGURES = {"e1": {"ecdf", "trajectories"}, "e2": {"mpr_volume", "cav_hdv"}, "e3": {"ablation_boxes"},
                    "e4": {"reward_weights"}, "e5": {"robustness"}, "e6": {"decision_time"},
                    "training": {"training_curves", "training_losses"}}


def test_every_report_writes_its_figures_as_valid_pngs_and_its_links_resolve(sections):
    out, made = sections
    for key, section in made.items():
        assert set(section.figures) == EXPECTED_FIGURES[key], key
        for path in section.figures.values():
            assert_png(path)
            assert path.parent == out / section.key
        linked = assert_links_resolve(section.markdown, out)
        assert set(section.figures.values()) <= set(linked), key
    report = write_report(list(made.values()), out, {"profile": "smoke", "code_version": "test"})
    text = report.read_text()
    assert all(f"## {s.title}" in text and f"(#{s.key})" in text for s in made.values())
    assert len(assert_links_resolve(text, out)) >= sum(len(s.figures) for s in made.values())
    # Written into another folder, the links are rewritten to still reach the figures.
    elsewhere = write_report(list(made.values()), out / "copy", {})
    assert_links_resolve(elsewhere.read_text(), out / "copy")


def test_variant_reports_say_how_long_the_variants_trained_beside_the_champion(sections):
    _, made = sections
    assert "retrained for 20,000 gradient steps" in made["e3"].markdown
    assert "the champion itself trained 50,000 steps" in made["e3"].markdown
    assert "retrained for" not in made["e4"].markdown  # a run.json without train_steps says nothing


def test_sections_embed_their_figures_for_the_dagster_ui(sections):
    _, made = sections
    inline = made["e1"].markdown_inline()
    assert inline.count("](data:image/png;base64,") == len(made["e1"].figures)
    assert ".png)" not in inline


def test_e2_tables_from_its_lazy_scan_equal_those_of_the_whole_steps(sections, experiments, monkeypatch):
    """E2's summaries read its steps.parquet one MPR x volume at a time (`Experiment.scan`, a lazy
    scan); its tables are those of every episode's steps summarized in one group-by from memory."""
    from pipelines import metrics
    from pipelines.reports.tables import ci_over_seeds

    _, made = sections
    d = experiments["e2"]
    steps, vehicles, decisions = (pl.read_parquet(d / f"{t}.parquet") for t in ("steps", "vehicles", "decisions"))
    collisions = pl.read_parquet(d / "collisions.parquet")
    kept = ["ttc_mean", "jerk_mean", "time_headway_mean", "near_miss_2s", "throughput_veh_per_h", "collisions",
            "reached_line_share", "travel_time_mean"]
    for key, by, cols in [("mpr_volume", ["mpr", "volume", "seed"], ["mpr", "volume"]),
                          ("cav_hdv", ["mpr", "is_cav", "seed"], ["mpr", "is_cav"])]:
        whole = ci_over_seeds(metrics._summarize(steps, vehicles, collisions, decisions, by), cols, kept)
        table = made["e2"].tables[key]
        assert table.height == whole.height > 0
        assert table.sort(cols).equals(whole.select(table.columns).sort(cols)), key
    # And the steps reach the summaries as a lazy scan, not read whole first.
    seen = []
    summarize = metrics.summarize
    monkeypatch.setattr(metrics, "summarize", lambda steps, *a, **k: seen.append(type(steps)) or summarize(steps, *a, **k))
    report_e2(d, d.parent / "e2_lazy_check")
    assert seen and all(t is pl.LazyFrame for t in seen), seen


def test_method_table_has_table4_columns_intervals_and_the_papers_values(sections, experiments):
    episodes = pl.read_parquet(experiments["e1"] / "episodes.parquet")
    table = method_table(episodes)
    for m in TABLE4_METRICS:
        assert {m, f"{m}_lo", f"{m}_hi"} <= set(table.columns)
    ours = table.filter(pl.col("seeds") > 0)
    assert sorted(ours["method"]) == ["bc", "crr", "idm"] and (ours["seeds"] == 2).all()
    for m in ("ttc_mean", "jerk_mean", "time_headway_mean", "near_miss_2s", "travel_time_mean"):
        assert ours[m].null_count() == 0, m
        assert (ours[f"{m}_lo"] <= ours[m]).all() and (ours[m] <= ours[f"{m}_hi"]).all(), m
    # The interval is the t-interval over the two seeds' episode values (CAV rows).
    crr = episodes.filter((pl.col("method") == "crr") & pl.col("is_cav")).sort("seed")["ttc_mean"].to_numpy()
    row = table.filter(pl.col("method") == "crr").row(0, named=True)
    half = 12.7062 * crr.std(ddof=1) / np.sqrt(2)
    assert row["ttc_mean"] == pytest.approx(crr.mean())
    assert row["ttc_mean_hi"] == pytest.approx(crr.mean() + half)
    assert row["ttc_mean_lo"] == pytest.approx(max(crr.mean() - half, 0.0))
    # The paper's values beside ours, and its methods we did not run kept for reference.
    assert row["paper_ttc_mean"] == 7.046 and row["paper_jerk_mean"] == 0.602 and row["paper_near_miss_2s"] == 0.4943
    assert table.filter(pl.col("method") == "idm")["paper_ttc_mean"].to_list() == [None]
    assert {"bcq", "td3", "mpc"} <= set(table.filter(pl.col("seeds") == 0)["method"])
    md = sections[1]["e1"].markdown
    assert "7.046" in md and "49.43 %" in md and "paper" in md
    # +0.5 m/s² everywhere: the law brakes it at every queue; it never overrides IDM or GLOSA.
    shield = dict(zip(ours["method"], ours["shield_share"]))
    assert shield["crr"] > 0.05 and shield["idm"] == 0.0 and shield["bc"] == 0.0
    assert "cut by the safety law" in md and "stops / CAV" in md and "black cross" in md
    # drive-check's verdict on the table, for the learned labels it holds (crr and bc here).
    from pipelines.evaluation import acceptance

    verdict = next(p for p in md.split("\n\n") if p.startswith("**Do the learned policies drive, and on their own?**"))
    checks = acceptance.drive_checks(ours)
    for m in ("crr", "bc"):
        failed = [c["criterion"] for c in checks[m] if not c["passed"]]
        assert (f"**{m} does not**: " in verdict) == bool(failed), (m, failed, verdict)
        assert all(f in verdict for f in failed)
    assert "bcq" not in verdict and "td3" not in verdict  # not in this E1: not judged here


def test_paper_tables_are_transcribed_from_the_paper():
    assert PAPER_TABLE4["glosa"] == {"ttc_mean": 1.873, "ttc_std": 4.420, "ttc_cv": 2.36, "jerk_mean": 1.168,
                                     "jerk_std": 1.971, "jerk_cv": 1.69, "time_headway_mean": 2.802,
                                     "time_headway_std": 5.681, "time_headway_cv": 2.03, "near_miss_2s": 0.8317,
                                     "near_miss_05s": 0.3376}
    assert set(PAPER_TABLE4) == {"bc", "bcq", "crr", "glosa", "mpc", "td3"}
    # The printed CVs are the printed std / mean, to the two decimals the paper gives.
    for row in PAPER_TABLE4.values():
        for m in ("ttc", "jerk", "time_headway"):
            assert row[f"{m}_cv"] == pytest.approx(row[f"{m}_std"] / row[f"{m}_mean"], abs=0.006)
    assert PAPER_TABLE5["v2i_loss"]["ttc_mean"] == 7.739 and PAPER_TABLE5["v2v_loss"]["time_headway_mean"] == 1.646
    assert {k: PAPER_TABLE5["none"][k] for k in ("ttc_mean", "jerk_mean", "time_headway_mean")} == \
        {k: PAPER_TABLE4["crr"][k] for k in ("ttc_mean", "jerk_mean", "time_headway_mean")}


def test_robustness_table_gives_the_change_against_no_fault_beside_table5(sections, experiments):
    episodes = pl.read_parquet(experiments["e5"] / "episodes.parquet")
    table = robustness_table(episodes)
    assert table["fault"].to_list() == ["none", "v2i_loss", "v2v_loss"]
    none = table.filter(pl.col("fault") == "none").row(0, named=True)
    assert none["ttc_mean_change"] == pytest.approx(0.0) and none["paper_ttc_mean"] == 7.046
    v2v = table.filter(pl.col("fault") == "v2v_loss").row(0, named=True)
    cav = episodes.filter(pl.col("is_cav")).sort("seed")
    f = cav.filter(pl.col("fault") == "v2v_loss")["jerk_mean"].to_numpy()
    b = cav.filter(pl.col("fault") == "none")["jerk_mean"].to_numpy()
    assert v2v["jerk_mean_change"] == pytest.approx(np.mean((f - b) / b))
    assert v2v["jerk_mean_change_lo"] <= v2v["jerk_mean_change"] <= v2v["jerk_mean_change_hi"]
    assert v2v["paper_ttc_mean"] == 7.299 and v2v["paper_scenario"] == "CRR without V2V"
    assert v2v["paper_ttc_mean_change"] == pytest.approx((7.299 - 7.046) / 7.046)
    md = sections[1]["e5"].markdown
    assert "CRR without SPaT" in md and "7.739" in md
    # A count that is 0 without the fault has no relative change (not infinity): the real
    # episodes with their collisions and braking counts set so, seed by seed.
    counted = episodes.with_columns(
        pl.when(pl.col("fault") == "none").then(0).otherwise(2).alias("emergency_braking"),
        pl.when(pl.col("fault") == "none").then(4).otherwise(6).alias("collisions"))
    v2v = robustness_table(counted).filter(pl.col("fault") == "v2v_loss").row(0, named=True)
    assert v2v["emergency_braking"] == 2 and v2v["emergency_braking_change"] is None
    assert v2v["collisions_change"] == pytest.approx(0.5)


def test_thin_inputs_are_reported_as_gaps_not_errors(experiments, tmp_path):
    """One seed, a method that never has a TTC, one volume, a missing weight cell, no cards."""
    e1 = experiments["e1"]
    thin = tmp_path / "e1_thin"
    thin.mkdir()
    no_ttc = pl.col("method") == "bc"
    for name in ("steps", "vehicles", "episodes", "collisions", "decisions"):
        df = pl.read_parquet(e1 / f"{name}.parquet").filter(pl.col("seed") == 0)
        if name == "steps":
            df = df.with_columns(pl.when(no_ttc).then(None).otherwise(pl.col("ttc")).alias("ttc"))
        if name == "episodes":
            df = df.with_columns(pl.when(no_ttc).then(None).otherwise(pl.col(c)).alias(c)
                                 for c in ("ttc_mean", "ttc_std", "ttc_cv"))
        df.write_parquet(thin / f"{name}.parquet")
    out = tmp_path / "reports"
    s1 = report_e1(thin, out / "e1_thin")  # and no run.json
    table = s1.tables["method_table"].filter(pl.col("seeds") > 0)
    assert (table["seeds"] == 1).all() and table["ttc_mean_lo"].null_count() == table.height
    assert table.filter(pl.col("method") == "bc")["ttc_mean"].to_list() == [None]
    gaps = " ".join(s1.gaps)
    assert "one seed" in gaps and "`bc` has no ttc values" in gaps and "run.json is missing" in gaps
    assert "**Gaps**" in s1.markdown
    for p in s1.figures.values():
        assert_png(p)

    e2 = tmp_path / "e2_one_volume"
    e2.mkdir()
    for name in ("steps", "vehicles", "episodes", "collisions", "decisions"):
        pl.read_parquet(experiments["e2"] / f"{name}.parquet").filter(pl.col("volume") == "low").write_parquet(
            e2 / f"{name}.parquet")
    s2 = report_e2(e2, out / "e2")
    assert any("one volume only" in g for g in s2.gaps) and set(s2.figures) == {"mpr_volume", "cav_hdv"}

    s4 = report_e4(experiments["e4"], out / "e4")
    assert any("cells have no result" in g for g in s4.gaps)  # (w1 2, w2 2) was not run
    empty = report_training([], out / "training")
    assert empty.figures == {} and "no model card" in empty.markdown
    s_train = report_training(cards(), out / "training")
    assert any("bc-v2" in g and "no evaluation curve" in g for g in s_train.gaps)
    assert any("bc-v1" in g and "no band" in g for g in s_train.gaps)


def test_t_quantiles_match_the_tables():
    for df, t in [(1, 12.706), (4, 2.776), (10, 2.228), (30, 2.042), (40, 2.021), (60, 2.000), (120, 1.980)]:
        assert t_quantile_975(df) == pytest.approx(t, abs=6e-4)
    with pytest.raises(ValueError):
        t_quantile_975(0)


def test_the_retraining_text_names_the_variants_that_were_not_trained_again():
    from types import SimpleNamespace

    from pipelines.experiments.variants import retraining_text

    run = {"train_steps": 50_000, "champion_steps": 50_000,
           "variants": {"full": {"model_version": "crr-v1", "reused": True},
                        "spat_minus": {"model_version": "crr-v3", "reused": False}}}
    text = retraining_text(SimpleNamespace(run=run))
    assert "retrained for 50,000 gradient steps" in text and "the champion itself" not in text
    assert "not trained again: full is `crr-v1`." in text and "spat_minus" not in text
    assert "not trained again" not in retraining_text(SimpleNamespace(run={**run, "variants": {}}))


def test_a_shares_interval_stays_within_0_and_1_and_other_metrics_only_at_0():
    from pipelines.reports.tables import ci_over_seeds

    # Two seeds, t(0.975, 1) = 12.7: the raw interval of a share would run far past 100 %.
    seeds = pl.DataFrame({"method": ["crr", "crr"], "seed": [0, 1], "reached_line_share": [0.1, 1.0],
                          "travel_time_mean": [40.0, 300.0]})
    row = ci_over_seeds(seeds, ["method"], ["reached_line_share", "travel_time_mean"]).row(0, named=True)
    assert (row["reached_line_share_lo"], row["reached_line_share_hi"]) == (0.0, 1.0)
    half = t_quantile_975(1) * np.std([40.0, 300.0], ddof=1) / np.sqrt(2)
    assert row["travel_time_mean_lo"] == 0.0 and row["travel_time_mean_hi"] == pytest.approx(170.0 + half)
    # A relative change is not a share: unclipped either way.
    change = ci_over_seeds(seeds, ["method"], ["reached_line_share"], non_negative=False).row(0, named=True)
    assert change["reached_line_share_lo"] < 0 and change["reached_line_share_hi"] > 1


def _under_variant_and_fault_labels(base: Path, res, reference: str, other: str, fault: str) -> dict[str, Path]:
    """Two methods' runs (one seed) under E3's, E4's and E5's labels: `reference` as each
    experiment's reference row (full, cell (1, 1), no fault), `other` as SPaT−, the cell (2, 1) and `fault`."""
    return {
        "e3": write_experiment(base, "e3_ablations", relabel(res, "variant", {reference: "full", other: "spat_minus"},
                                                             method="crr"),
                               seeds=1, variants={"full": {"mdp_variant": "full"}, "spat_minus": {"mdp_variant": "spat_minus"}}),
        "e4": write_experiment(base, "e4_reward_weights", relabel(res, "variant", {reference: "w11", other: "w21"},
                                                                  method="crr"),
                               seeds=1, variants={"w11": {"weight1": 1, "weight2": 1}, "w21": {"weight1": 2, "weight2": 1}}),
        "e5": write_experiment(base, "e5_robustness", relabel(res, "fault", {reference: "none", other: fault}, method="crr"),
                               seeds=1, faults={"none": {}, fault: {fault: True}}),
    }


@pytest.fixture(scope="module")
def stalled(session_root, tmp_path_factory) -> dict[str, Path]:
    """IDM beside a stand-in that brakes at 2 m/s² in the zone (its CAVs stop and never reach the
    line: real SUMO, one seed), under E3's, E4's and E5's labels (E5's V2I loss), and under E2's."""
    base = tmp_path_factory.mktemp("stalled")
    res = evaluate(scenario_grid({"idm": "idm", "stall": "constant:-2"}, [1.0], ["medium"], 1, SCN), session_root)
    mixed = evaluate(scenario_grid({"crr": "constant:-2"}, [0.0, 1.0], ["medium"], 1, SCN), session_root)
    return {"e2": write_experiment(base, "e2_mixed_traffic", mixed, seeds=1, methods={"crr": {"controller": "constant:-2"}}),
            **_under_variant_and_fault_labels(base, res, "idm", "stall", "v2i_loss")}


def test_a_row_whose_vehicles_stall_is_marked_as_not_driving_not_read_as_safer(stalled, tmp_path):
    from pipelines.experiments.driving import MARK, not_driving

    table = robustness_table(pl.read_parquet(stalled["e5"] / "episodes.parquet"))
    stall = table.filter(pl.col("fault") == "v2i_loss").row(0, named=True)
    assert stall["reached_line_share"] < 0.5  # the stand-in really stalls its CAVs
    assert not_driving(table, "fault", "none", by=["method"]) == {("crr", "v2i_loss")}
    for key, report, name in [("e2", report_e2, "| 1 ("), ("e3", report_e3, "SPaT−"), ("e4", report_e4, "w21"),
                              ("e5", report_e5, "v2i_loss")]:
        section = report(stalled[key], tmp_path / key)
        md = section.markdown
        assert "**Not every row drives.**" in md, key
        marked = [line for line in md.splitlines() if line.startswith("|") and MARK in line]
        assert len(marked) == 1 and name in marked[0], (key, marked)
        assert MARK not in next(line for line in md.splitlines() if line.startswith("|") and
                                ("| none |" in line or "| Full |" in line or "| w11 |" in line or "| 0 |" in line)), key
        for figure in section.figures.values():
            assert_png(figure)
        # Under lost SPaT (the stalled row's fault here) E5 says why a policy can stall there.
        assert (e5_robustness.LOST_SPAT_NOTE in md) == (key == "e5"), key


def test_rows_that_drive_are_not_marked(sections):
    from pipelines.experiments.driving import MARK

    for key in ("e2", "e3", "e4", "e5"):
        assert "Not every row drives" not in sections[1][key].markdown and MARK not in sections[1][key].markdown, key
    assert e5_robustness.LOST_SPAT_NOTE not in sections[1]["e5"].markdown  # its v2i_loss row drives


@pytest.fixture(scope="module")
def floored(session_root, tmp_path_factory) -> dict[str, Path]:
    """IDM beside a stand-in that always asks for +2.6 m/s² (the safety law brakes it at every
    queue and red, so its CAVs reach the line like IDM's: real SUMO, one seed), under E3's, E4's and
    E5's labels (E5's V2V loss)."""
    base = tmp_path_factory.mktemp("floored")
    res = evaluate(scenario_grid({"idm": "idm", "floor": "constant:2.6"}, [1.0], ["medium"], 1, SCN), session_root)
    return _under_variant_and_fault_labels(base, res, "idm", "floor", "v2v_loss")


def test_a_row_the_safety_law_drove_is_named_and_not_read_as_the_policys_safety(floored, tmp_path):
    from pipelines.driving_criteria import SHIELD_MAX
    from pipelines.experiments.driving import MARK

    table = robustness_table(pl.read_parquet(floored["e5"] / "episodes.parquet"))
    shares = dict(zip(table["fault"], table["shield_share"]))
    assert shares["v2v_loss"] > SHIELD_MAX and shares["none"] == 0.0  # the law really drove the stand-in
    for key, report, name in [("e3", report_e3, "SPaT−: "), ("e4", report_e4, "`w21`: "), ("e5", report_e5, "`v2v_loss`: ")]:
        md = report(floored[key], tmp_path / key).markdown
        law = next(p for p in md.split("\n\n") if p.startswith("**The safety law drove some rows.**"))
        assert name in law, key
        assert law.count("%") == 3, law  # one row: the limit, its share and its reference's
        assert MARK not in md, key  # it drives: its CAVs reach the line
