"""The Dagster instance lives under the data root: `$ILSG_HOME/dagster`, configured by the repo's dagster.yaml."""

import os
import shutil
from pathlib import Path

import dagster as dg

from pipelines.paths import REPO_ROOT, DataRoot


def prepare_dagster_home(root: DataRoot) -> Path:
    """Create `$ILSG_HOME/dagster` with the repo's dagster.yaml (refreshed when it changed)."""
    home = root.dagster
    home.mkdir(parents=True, exist_ok=True)
    source, target = REPO_ROOT / "dagster.yaml", home / "dagster.yaml"
    if not target.exists() or target.read_bytes() != source.read_bytes():
        shutil.copyfile(source, target)
    return home


CODE_LOCATION = "ilsg"


def write_workspace(root: DataRoot) -> Path:
    """A workspace file for `dagster dev`: this checkout's definitions as code location `ilsg`."""
    path = prepare_dagster_home(root) / "workspace.yaml"
    path.write_text(
        "# Written by `ilsg ui`; edits are overwritten.\n"
        "load_from:\n"
        "  - python_module:\n"
        "      module_name: ilsg_assets.definitions\n"
        f"      location_name: {CODE_LOCATION}\n"
        f"      working_directory: {REPO_ROOT}\n"
    )
    return path


def instance_for(root: DataRoot) -> dg.DagsterInstance:
    """The persistent instance of this data root (a user's own DAGSTER_HOME wins if set)."""
    if "DAGSTER_HOME" not in os.environ:
        os.environ["DAGSTER_HOME"] = str(prepare_dagster_home(root))
    return dg.DagsterInstance.get()
