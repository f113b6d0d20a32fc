"""Bad input at the command line ends in a one-line message naming the file, never a traceback (issue #11)."""

from __future__ import annotations

import gzip
import json

import pytest
from click.testing import CliRunner

from ilsg_cli.main import cli
from pipelines import citysim
from tests.conftest import copy_drop


def _one_line_error(res, *words: str) -> str:
    assert res.exit_code == 1, res.output
    assert "Traceback" not in res.output
    assert res.exception is None or isinstance(res.exception, SystemExit), res.exception
    lines = [line for line in res.output.splitlines() if all(w in line for w in words)]
    assert lines, res.output
    return lines[0]


def test_validate_and_mdp_refuse_a_gzip_file_named_csv_in_one_line(tiny_drop, tmp_path):
    path = tiny_drop / citysim.TRAJECTORIES_FILE
    path.write_bytes(gzip.compress(path.read_bytes()))
    for args in (["validate", str(tiny_drop)], ["mdp", str(tiny_drop), "--out", str(tmp_path / "t.parquet")]):
        res = CliRunner().invoke(cli, args)
        line = _one_line_error(res, str(path), "gzip-compressed")
        assert line.startswith("invalid drop: ")
    assert not (tmp_path / "t.parquet").exists()


@pytest.mark.parametrize("name", ["a,b[1]", "my drop", "dr\u00f8p"])
def test_validate_refuses_a_folder_whose_name_is_not_a_drop_id(small_drop, tmp_path, name):
    drop = copy_drop(small_drop, tmp_path, name, max_rows=20)
    res = CliRunner().invoke(cli, ["validate", str(drop)])
    _one_line_error(res, "is not a drop id", name)


def test_a_parent_folder_with_glob_characters_is_read_literally(small_drop, tmp_path):
    drop = copy_drop(small_drop, tmp_path / "x[1] *", "fine", max_rows=20)
    res = CliRunner().invoke(cli, ["validate", str(drop)])
    assert res.exit_code == 0, res.output
    assert json.loads(res.output)["rows"] == 20


@pytest.mark.parametrize("content", ["{not json", "[1, 2]", '{"version": 3}', "\udcff"])
def test_models_list_and_show_name_a_malformed_card(tmp_path, content):
    home = tmp_path / "home"
    cards = home / "registry" / "cards"
    cards.mkdir(parents=True)
    path = cards / "crr-v1.json"
    if content == "\udcff":
        path.write_bytes(b"\xff\xfe garbage")
    else:
        path.write_text(content)
    for args in (["models", "list"], ["models", "show", "crr-v1"]):
        res = CliRunner().invoke(cli, ["--home", str(home), *args])
        line = _one_line_error(res, str(path))
        assert "card" in line


def test_replace_drop_refuses_a_drop_that_is_not_in_the_lake(tmp_path, monkeypatch):
    home = tmp_path / "home"
    (home / "landing").mkdir(parents=True)
    monkeypatch.delenv("DAGSTER_HOME", raising=False)
    res = CliRunner().invoke(cli, ["--home", str(home), "replace-drop", "nothing_here"])
    _one_line_error(res, "not in the lake", "nothing_here")


def test_train_from_a_study_without_a_completed_trial_says_so(small_dataset, tmp_path, monkeypatch):
    import optuna

    from pipelines.drops.dataset import write_dataset
    from pipelines.learning.studies import POSTGRES_ENV, StudyStore
    from pipelines.paths import DataRoot

    monkeypatch.delenv(POSTGRES_ENV, raising=False)
    root = DataRoot(tmp_path / "home")
    write_dataset(root, small_dataset)
    study = optuna.create_study(study_name="s", storage=StudyStore(root, url=None).storage("s"))
    study.tell(study.ask(), state=optuna.trial.TrialState.FAIL)  # a study whose trials all failed so far
    res = CliRunner().invoke(cli, ["--home", str(root.home), "--profile", "smoke", "train", "--algo", "crr",
                                   "--from-study", "s", "--steps", "1", "--out", str(tmp_path / "m.pt")])
    line = _one_line_error(res, "no completed trial", "'s'")
    assert "1 trials" in line and not (tmp_path / "m.pt").exists()
