"""The lineage's `drop_file_unchanged` compares the landing file's hash with the lake's (issue #11):
a drop file replaced under its id shows as changed, with both hashes, instead of "unchanged"."""

from __future__ import annotations

import shutil

from pipelines import citysim
from pipelines.drops.ingest import file_sha256
from pipelines.paths import DataRoot
from warehouse.load import load_warehouse
from warehouse.query import run_query

LINEAGE = ("SELECT DISTINCT drop_file, drop_sha256, lake_sha256, landing_sha256, drop_file_unchanged, "
           "card_matches_lake FROM lineage WHERE method = 'crr' AND experiment = 'e1_methods' ORDER BY drop_file")


def test_the_lineage_says_changed_when_the_landing_file_is_not_what_the_lake_holds(wh_root, small_drop, tmp_path):
    # A copy of the shared warehouse data root, with the drop where it lands.
    root = DataRoot(tmp_path / "home")
    shutil.copytree(wh_root["root"].home, root.home)
    drop_id = wh_root["drop_id"]
    landing = root.landing / drop_id
    shutil.copytree(small_drop, landing)
    load_warehouse(root, "smoke")
    rows = run_query(LINEAGE, root).to_dicts()
    assert len(rows) == 3 and all(r["drop_file_unchanged"] and r["card_matches_lake"] for r in rows)
    old = wh_root["sha256"][citysim.TRAJECTORIES_FILE]
    # Another valid file under the same id (its first 1,000 rows).
    path = landing / citysim.TRAJECTORIES_FILE
    path.write_text("\n".join(path.read_text().splitlines()[:1001]) + "\n")
    new = file_sha256(path)
    load_warehouse(root, "smoke")
    by_file = {r["drop_file"]: r for r in run_query(LINEAGE, root).to_dicts()}
    traj = by_file["trajectories_csv"]
    assert traj["drop_file_unchanged"] is False
    assert (traj["lake_sha256"], traj["landing_sha256"], traj["drop_sha256"]) == (old, new, old)
    assert traj["card_matches_lake"] is True  # the model was trained on what the lake holds
    assert by_file["drop_json"]["drop_file_unchanged"] is True
    # A landing file that is gone is not "unchanged" either.
    path.unlink()
    load_warehouse(root, "smoke")
    traj = {r["drop_file"]: r for r in run_query(LINEAGE, root).to_dicts()}["trajectories_csv"]
    assert traj["drop_file_unchanged"] is False and traj["landing_sha256"] is None
