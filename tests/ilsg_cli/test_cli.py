"""The command line, run as a user would."""

from __future__ import annotations

import json

import polars as pl
from click.testing import CliRunner

from ilsg_cli.main import cli
from models.hardware import default_precision, native_bf16
from pipelines import citysim
from pipelines.paths import DataRoot


def _json(output: str) -> dict:
    """The command's indented JSON object, after whatever progress and library logs came first."""
    return json.loads(output[output.index('{\n  "'):])


def test_validate_prints_a_summary_or_the_problem(tiny_drop):
    ok = CliRunner().invoke(cli, ["validate", str(tiny_drop)])
    assert ok.exit_code == 0, ok.output
    summary = json.loads(ok.output)
    assert summary["drop_id"] == "tiny" and summary["rows"] == 300
    (tiny_drop / citysim.DROP_META_FILE).write_text("{")
    bad = CliRunner().invoke(cli, ["validate", str(tiny_drop)])
    assert bad.exit_code == 1
    assert "drop.json" in bad.output and "malformed JSON" in bad.output


def test_synth_writes_a_drop_that_validates(tmp_path):
    out = tmp_path / "landing" / "cli_drop"
    res = CliRunner().invoke(cli, ["synth", "--minutes", "0.5", "--seed", "5", "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert "trajectories" in res.output
    assert CliRunner().invoke(cli, ["validate", str(out)]).exit_code == 0


def test_mdp_writes_transitions_or_nothing(small_drop, tiny_drop, tmp_path):
    out = tmp_path / "out" / "t.parquet"
    res = CliRunner().invoke(cli, ["mdp", str(small_drop), "--out", str(out)])
    assert res.exit_code == 0, res.output
    summary = json.loads(res.output)
    t = pl.read_parquet(out)
    assert summary["transitions"] == t.height > 0 and summary["episodes"] == t["episode_id"].n_unique()
    config = tmp_path / "w.json"
    config.write_text(json.dumps({"reward": {"w1": 2.0}}))
    out2 = tmp_path / "out" / "w.parquet"
    assert CliRunner().invoke(cli, ["mdp", str(small_drop), "--out", str(out2), "--config", str(config)]).exit_code == 0
    assert (pl.read_parquet(out2)["r"] - t["r"] - t["r_e"]).abs().max() < 1e-9
    # A bad drop: an error naming file, column and line; nothing written.
    lines = (tiny_drop / citysim.TRAJECTORIES_FILE).read_text().splitlines()
    lines[3] = lines[3].replace(",", ",x", 1)
    (tiny_drop / citysim.TRAJECTORIES_FILE).write_text("\n".join(lines) + "\n")
    bad_out = tmp_path / "bad" / "t.parquet"
    res = CliRunner().invoke(cli, ["mdp", str(tiny_drop), "--out", str(bad_out)])
    assert res.exit_code == 1
    assert "trajectories.csv" in res.output and "column 'carId'" in res.output and "line 4" in res.output
    assert not bad_out.exists() and not (bad_out.parent.exists() and any(bad_out.parent.iterdir()))
    config.write_text(json.dumps({"rewards": {}}))
    res = CliRunner().invoke(cli, ["mdp", str(small_drop), "--out", str(out), "--config", str(config)])
    assert res.exit_code == 2 and "unknown MDP config field" in res.output


def test_bench_commands_report_their_figures_next_to_the_floor():
    for name, key in (("mdp", "mdp_s"), ("ingest", "ingest_s")):
        res = CliRunner().invoke(cli, ["bench", name, "--minutes", "0.25", "--json"])
        assert res.exit_code == 0, res.output
        out = json.loads(res.output)
        assert {key, "floor_s", "ratio", "rows", "peak_rss_mb"} <= set(out)
        # The ratio is taken before rounding the two times to milliseconds.
        assert abs(out["ratio"] - out[key] / out["floor_s"]) < 0.05 * out["ratio"]
        assert out["rows"] > 0


def test_eval_writes_the_contract_tables_and_prints_the_summary(tmp_path):
    out = tmp_path / "ev"
    res = CliRunner().invoke(cli, ["eval", "--method", "glosa", "--mpr", "0.5", "--volume", "low",
                                   "--seeds", "1", "--duration", "120", "--warmup", "20", "--workers", "1",
                                   "--out", str(out)])
    assert res.exit_code == 0, res.output
    steps = pl.read_parquet(out / "steps.parquet")
    assert steps.columns[:19] == ["eval_id", "method", "mpr", "volume", "seed", "variant", "fault", "veh_id",
                                  "is_cav", "t_s", "lane", "d", "v", "a", "jerk", "gap", "ttc", "time_headway",
                                  "phase"]
    assert set(steps["method"]) == {"glosa"} and steps["is_cav"].any() and (~steps["is_cav"]).any()
    summary = pl.read_parquet(out / "summary.parquet")
    assert summary.height == 2 and "near_miss_2s" in summary.columns  # CAVs and HDVs
    assert "glosa" in res.output
    bad = CliRunner().invoke(cli, ["eval", "--method", "policy:champion", "--out", str(tmp_path / "x")])
    assert bad.exit_code == 2 and "registry" in bad.output


def test_bench_sim_reports_the_harness_next_to_plain_sumo():
    res = CliRunner().invoke(cli, ["bench", "sim", "--duration", "60", "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.output)
    assert {"controlled_s", "bare_sumo_s", "ratio", "mpc_ms_per_decision", "policy_ms_per_decision"} <= set(out)
    assert out["mpc_ms_per_decision"] > 0 and out["decisions"] > 0 and out["policy_ms_per_decision"] > 0


def test_train_on_the_lake_dataset_then_evaluate_the_policy_in_sumo(small_drop, tmp_path):
    from pipelines.drops.dataset import build_dataset, write_dataset
    from pipelines.drops.ingest import read_drop
    from pipelines.drops.mdp import MdpConfig, build_transitions

    home = tmp_path / "home"
    drop = read_drop(small_drop)
    t = build_transitions(drop.trajectories, drop.signal_timing, drop.meta).transitions
    write_dataset(DataRoot(home), build_dataset({"small": t}, {"small": drop.sha256}, MdpConfig(), "smoke"))
    ckpt = tmp_path / "bc.pt"
    res = CliRunner().invoke(cli, ["--home", str(home), "train", "--algo", "bc", "--steps", "30", "--seeds", "0,1",
                                   "--batch-size", "64", "--out", str(ckpt)])
    assert res.exit_code == 0, res.output
    assert _json(res.output)["steps"] == 30 and ckpt.exists()
    out = tmp_path / "ev"
    res = CliRunner().invoke(cli, ["--home", str(home), "eval", "--method", f"policy:{ckpt}", "--duration", "120",
                                   "--warmup", "20", "--seeds", "1", "--workers", "1", "--out", str(out)])
    assert res.exit_code == 0, res.output
    decisions = pl.read_parquet(out / "decisions.parquet")
    assert decisions["decisions"][0] > 0
    assert pl.read_parquet(out / "collisions.parquet").height == 0  # the shield holds for a barely trained policy


def test_tune_runs_and_resumes_the_study_on_the_lake_dataset(small_drop, tmp_path):
    import optuna

    from pipelines.drops.dataset import build_dataset, write_dataset
    from pipelines.drops.ingest import read_drop
    from pipelines.drops.mdp import MdpConfig, build_transitions
    from pipelines.learning.studies import journal

    home = tmp_path / "home"
    drop = read_drop(small_drop)
    t = build_transitions(drop.trajectories, drop.signal_timing, drop.meta).transitions
    write_dataset(DataRoot(home), build_dataset({"small": t}, {"small": drop.sha256}, MdpConfig(), "smoke"))
    res = CliRunner().invoke(cli, ["--home", str(home), "--profile", "smoke", "tune", "--trials", "1"])
    assert res.exit_code == 0, res.output
    out = _json(res.output)
    assert out["trials"] == 1 and (home / "optuna" / "crr.journal").exists()
    # A tuner killed mid-trial left one RUNNING: the next one fails it and runs its own.
    optuna.create_study(study_name="crr", storage=journal(home / "optuna" / "crr.journal"), direction="maximize",
                        load_if_exists=True).ask()
    res = CliRunner().invoke(cli, ["--home", str(home), "--profile", "smoke", "tune", "--trials", "2"])
    best = _json(res.output)
    assert best["trials"] == 3 and best["finished"] == 2
    # Progress on stderr: the study's finished trials (the resumed one counted, the failed one not) of
    # those wanted, the best value.
    bar = res.stderr.replace("\r", "\n").splitlines()
    assert any(line.startswith("tune crr") and "2/2" in line and "trial" in line and "best=" in line for line in bar), bar
    assert not any("3/2" in line for line in bar), bar
    assert any(line.startswith("tune crr") and "1/2" in line for line in bar), bar  # resumed: starts at the one held
    # How the pruner spent the budget: the finished trials evaluated at each rung of the schedule.
    assert best["pruning"]["finished"] == 2 and best["pruning"]["rungs"][0] == {
        "epoch": 1, "trials": 2, "share": 1.0, "of_previous": None}
    # The best trial retrained and registered: its card names the study and the trial.
    res = CliRunner().invoke(cli, ["--home", str(home), "--profile", "smoke", "train", "--algo", "crr",
                                   "--from-study", "crr", "--steps", "5", "--register"])
    assert res.exit_code == 0, res.output
    version = _json(res.output)["version"]
    card = json.loads(CliRunner().invoke(cli, ["--home", str(home), "models", "show", version]).output)
    assert card["optuna"]["trial"] == best["best_trial"] and card["optuna"]["study"] == "crr"
    assert card["hyperparameters"]["actor_lr"] == best["best_params"]["actor_lr"]
    assert card["dataset_id"] and card["drops"]["small"]["trajectories.csv"]
    assert card["precision"] == default_precision()  # bf16 only where this machine has it in hardware
    assert card["machine"]["native_bf16"] == native_bf16("cpu") and card["machine"]["cpu"]
    assert (card["machine"]["bf16_unit"] is not None) == card["machine"]["native_bf16"]
    assert card["machine"]["cpu_capability"]
