"""The main job's guarantees (issue #11) on a real instance under the data root, with the real ingest,
MDP, dataset and warehouse assets (the chain cut to the dataset and the warehouse, so that it takes
seconds): a bad drop is set aside while the rest comes up to date, and nothing done is run again; a
drop that changed under its id is refused with both hashes, and the warehouse's lineage shows it;
`replace_drop` re-ingests it and everything downstream with the new hashes."""

from __future__ import annotations

import gzip
import json

import dagster as dg
import pytest
from click.testing import CliRunner

from ilsg_assets.defs.ingest.assets import raw_drop
from ilsg_assets.defs.ingest.checks import raw_signal_timing_schema, raw_trajectories_schema
from ilsg_assets.defs.ingest.partitions import drops_partitions
from ilsg_assets.defs.ingest.sensors import drop_job
from ilsg_assets.defs.mdp.assets import mdp_dataset, mdp_transitions
from ilsg_assets.defs.resources import resources_for
from ilsg_assets.defs.warehouse.assets import warehouse
from ilsg_assets.instance import instance_for
from ilsg_assets.main_job import ALL_DROPS, replace_drop, run_main_job
from ilsg_cli.main import cli
from pipelines import citysim
from pipelines.drops.ingest import file_sha256, lake_hashes
from pipelines.paths import DataRoot
from pipelines.profiles import get_profile
from tests.conftest import copy_drop
from warehouse.query import run_query


@pytest.fixture
def root(tmp_path, monkeypatch) -> DataRoot:
    root = DataRoot(tmp_path / "home")
    root.landing.mkdir(parents=True)
    monkeypatch.setenv("ILSG_HOME", str(root.home))
    monkeypatch.delenv("DAGSTER_HOME", raising=False)  # the instance under the data root, as `ilsg run` has it
    return root


def _defs(root: DataRoot) -> dg.Definitions:
    chain = dg.define_asset_job("chain_job", selection=dg.AssetSelection.assets("mdp_dataset", "warehouse"))
    return dg.Definitions(assets=[raw_drop, mdp_transitions, mdp_dataset, warehouse],
                          asset_checks=[raw_trajectories_schema, raw_signal_timing_schema],
                          jobs=[drop_job, chain], resources=resources_for(home=str(root.home), profile="smoke"))


def _edit_speed(path, row: int, value: str) -> None:
    lines = path.read_text().splitlines()
    header = lines[0].split(",")
    cells = lines[row + 1].split(",")
    cells[header.index("speed")] = value
    lines[row + 1] = ",".join(cells)
    path.write_text("\n".join(lines) + "\n")


def _no_synth(drop_id: str) -> None:
    raise AssertionError("landing/ has drops: nothing is synthesized")


def _drop_files(root: DataRoot, drop: str) -> dict:
    rows = run_query(f"SELECT file, sha256, landing_sha256 FROM drop_files WHERE drop_id = '{drop}'", root)
    return {r["file"]: (r["sha256"], r["landing_sha256"]) for r in rows.to_dicts()}


def test_a_bad_drop_is_set_aside_a_changed_drop_refused_and_replace_drop_brings_the_new_one(root, small_drop):
    good = copy_drop(small_drop, root.landing, "good")
    bad = copy_drop(small_drop, root.landing, "bad", max_rows=200)
    _edit_speed(bad / citysim.TRAJECTORIES_FILE, 20, "1e308")  # issue #11: accepted before
    copy_drop(small_drop, root.landing, "my drop", max_rows=50)  # not a drop id
    defs, profile = _defs(root), get_profile("smoke")
    said: list[str] = []

    first = run_main_job(root, profile, defs, _no_synth, say=said.append)
    assert set(first.failed) == {"bad", "my drop"}, first.failed
    assert "column 'speed', line 22" in first.failed["bad"] and "120 mph" in first.failed["bad"]
    assert "is not a drop id" in first.failed["my drop"]
    assert ALL_DROPS in first.run_ids and ALL_DROPS not in first.failed  # the chain came up to date without them
    instance = instance_for(root)
    assert instance.get_dynamic_partitions(drops_partitions.name) == ["good"]  # the bad drop set aside
    assert not root.lake_partition("raw_trajectories", "bad").exists()
    assert json.loads((root.lake / "mdp_dataset" / "manifest.json").read_text())["drops"].keys() == {"good"}

    # Again: the bad drop is reported again, and nothing that is done runs again.
    second = run_main_job(root, profile, defs, _no_synth, say=said.append)
    assert set(second.failed) == {"bad", "my drop"}
    assert set(second.run_ids) == {"bad"}, "neither the good drop nor the chain ran again"

    # The good drop changes under its id: refused on the next run, with both hashes; the lake keeps it.
    old = lake_hashes(root, "good")["trajectories_csv"]
    _edit_speed(good / citysim.TRAJECTORIES_FILE, 5, "29.5")
    new = file_sha256(good / citysim.TRAJECTORIES_FILE)
    third = run_main_job(root, profile, defs, _no_synth, say=said.append)
    message = third.failed["good"]
    assert "'good' changed after it was ingested" in message and citysim.TRAJECTORIES_FILE in message
    assert old in message and new in message and "ilsg replace-drop good" in message
    assert ALL_DROPS not in third.run_ids and lake_hashes(root, "good")["trajectories_csv"] == old
    # The warehouse was reloaded: the lineage's inputs say the landing file is not what the lake holds.
    assert "warehouse" in third.run_ids and "warehouse" not in third.failed
    assert _drop_files(root, "good")["trajectories_csv"] == (old, new)
    assert _drop_files(root, "good")["drop_json"][0] == _drop_files(root, "good")["drop_json"][1]

    # Replaced on purpose: re-ingested, and everything downstream carries the new hash.
    replaced = replace_drop(root, profile, defs, "good", say=said.append)
    assert not replaced.failed, replaced.failed
    assert lake_hashes(root, "good")["trajectories_csv"] == new
    manifest = json.loads((root.lake / "mdp_dataset" / "manifest.json").read_text())
    assert manifest["drops"]["good"]["trajectories_csv"] == new
    assert _drop_files(root, "good")["trajectories_csv"] == (new, new)
    fourth = run_main_job(root, profile, defs, _no_synth, say=said.append)
    assert set(fourth.failed) == {"bad", "my drop"} and set(fourth.run_ids) == {"bad"}
    # A drop that was never ingested cannot be "replaced".
    assert "not in the lake" in replace_drop(root, profile, defs, "bad", say=said.append).failed["bad"]


def test_ilsg_run_exits_non_zero_naming_a_bad_drop_in_one_line(root, small_drop):
    bad = copy_drop(small_drop, root.landing, "packed", max_rows=100)
    path = bad / citysim.TRAJECTORIES_FILE
    path.write_bytes(gzip.compress(path.read_bytes()))  # a gzip file named trajectories.csv
    res = CliRunner().invoke(cli, ["--home", str(root.home), "--profile", "smoke", "run"])
    assert res.exit_code == 1, res.output
    assert "Traceback" not in res.output and "UnicodeDecodeError" not in res.output
    lines = [line for line in res.output.splitlines() if "gzip-compressed" in line]
    assert lines and str(path) in lines[0]
    assert "packed: SET ASIDE" in res.output and "set aside: packed" in res.output
    assert "no drop is in the lake" in res.output
    assert not root.lake.exists() or not any(p.is_file() for p in root.lake.rglob("*"))
