"""The MDP assets on a real Dagster instance: per-drop transitions with checks, then the dataset."""

from __future__ import annotations

import json

import dagster as dg
import polars as pl

from ilsg_assets.defs.ingest.assets import raw_drop
from ilsg_assets.defs.ingest.partitions import drops_partitions
from ilsg_assets.defs.mdp.assets import mdp_dataset, mdp_transitions
from ilsg_assets.defs.mdp.checks import mdp_accounting, mdp_no_nan, mdp_transitions_schema
from ilsg_assets.defs.mdp.resources import MdpResource
from ilsg_assets.defs.resources import resources_for
from pipelines.drops.dataset import read_dataset
from pipelines.paths import DataRoot
from tests.conftest import copy_drop

ASSETS = [raw_drop, mdp_transitions, mdp_transitions_schema, mdp_accounting, mdp_no_nan]


def test_mdp_assets_build_checked_transitions_and_a_dataset_over_all_drops(tmp_path, small_drop):
    root = DataRoot(tmp_path / "home")
    for name in ("drop_a", "drop_b"):
        copy_drop(small_drop, root.landing, name)
    resources = resources_for(home=str(root.home), profile="smoke")
    with dg.instance_for_test() as instance:
        instance.add_dynamic_partitions(drops_partitions.name, ["drop_a", "drop_b"])
        for name in ("drop_a", "drop_b"):
            res = dg.materialize(ASSETS, partition_key=name, instance=instance, resources=resources,
                                 selection=["raw_trajectories", "raw_signal_timing", "drop_manifest", "mdp_transitions"])
            assert res.success
            checks = res.get_asset_check_evaluations()
            assert {c.check_name for c in checks} == {"mdp_transitions_schema", "mdp_accounting", "mdp_no_nan"}
            assert all(c.passed for c in checks)
        mat = instance.get_latest_materialization_event(dg.AssetKey("mdp_transitions")).asset_materialization
        md = mat.metadata
        t = pl.read_parquet(root.lake_partition("mdp_transitions", "drop_b"))
        assert md["dagster/row_count"].value == t.height > 0
        assert md["episodes"].value == t["episode_id"].n_unique()
        assert 0 < md["share_with_leader"].value < 1
        assert md["state_distributions"].value.startswith("![state distributions](data:image/png;base64,")
        figure = root.reports / "mdp" / "drop_b" / "state_distributions.png"
        assert figure.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert sum(md[f"dropped {r}"].value for r in ("not_on_study_lanes", "wrong_direction", "no_transition",
                                                      "path_too_short")) + md["episodes"].value == md["vehicles_in"].value

        res = dg.materialize([mdp_transitions, mdp_dataset], instance=instance, resources=resources,
                             selection=["mdp_dataset"])
        assert res.success
        ds = read_dataset(root)
        assert ds.transitions.height == 2 * t.height
        assert set(ds.transitions["split"]) == {"train", "validation"}
        # The split is by episode: no episode is on both sides.
        sides = ds.transitions.group_by("episode_id").agg(pl.col("split").n_unique())
        assert (sides["split"] == 1).all()
        train = ds.transitions.filter(pl.col("split") == "train")
        assert abs(ds.stats["v"]["mean"] - train["v"].mean()) < 1e-9
        assert sorted(ds.manifest["drops"]) == ["drop_a", "drop_b"]
        assert len(ds.manifest["drops"]["drop_a"]["trajectories_csv"]) == 64
        assert ds.manifest["profile"] == "smoke" and ds.manifest["state_features"][0] == "d"
        md = instance.get_latest_materialization_event(dg.AssetKey("mdp_dataset")).asset_materialization.metadata
        assert md["dataset_id"].value == ds.dataset_id
        # Another variant is another dataset id, recorded with its config.
        relvel = {**resources, "mdp": MdpResource(variant="relvel_minus")}
        assert dg.materialize([mdp_transitions, mdp_dataset], instance=instance, resources=relvel,
                              selection=["mdp_dataset"]).success
        ds2 = read_dataset(root)
        assert ds2.dataset_id != ds.dataset_id
        assert "dv" not in ds2.manifest["state_features"]
        assert json.loads((root.lake_table("mdp_dataset") / "manifest.json").read_text())["mdp_config"]["relative_motion"] is False
