"""An asset's code version moves with the code it reaches and with nothing else."""

from __future__ import annotations

import pytest

from pipelines import code_versions as cv
from pipelines.paths import REPO_ROOT

CACHED = (cv.imports_of, cv.module_file, cv.reached_files, cv.module_code_version)


@pytest.fixture
def tree(tmp_path, monkeypatch):
    """A small project: pipelines.a imports b inside a function, c is imported by nobody, sub picks
    its modules by name (importlib), and the package holds a SQL file."""
    files = {
        "pipelines/__init__.py": "",
        "pipelines/a.py": "import os\n\ndef f():\n    from pipelines import b\n    return b.X\n",
        "pipelines/b.py": "X = 1\n",
        "pipelines/c.py": "Y = 2\n",
        "pipelines/rel.py": "from .c import Y\nfrom . import b\n",
        "pipelines/wrapped.py": '"""Read\nfrom the data, import nothing."""\nfrom pipelines.b import (\n    X,\n)\n'
                                "import pipelines.c, \\\n    os\n",
        "pipelines/queries/q.sql": "SELECT 1\n",
        "pipelines/uses_sub.py": "from pipelines.sub import pick\n",
        "pipelines/sub/__init__.py": "import importlib\n\ndef pick(n):\n    return importlib.import_module(n)\n",
        "pipelines/sub/site_x.py": "SITE = 'x'\n",
        "pipelines/sub/data/site.xml": "<net/>\n",
    }
    for name, text in files.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text(text)
    monkeypatch.setattr(cv, "REPO_ROOT", tmp_path)

    def version(module: str) -> str:
        for f in CACHED:
            f.cache_clear()
        return cv.module_code_version(module)

    yield tmp_path, version
    for f in CACHED:
        f.cache_clear()


def test_the_version_moves_with_a_module_imported_inside_a_function_and_the_packages_sql(tree):
    root, version = tree
    before = version("pipelines.a")
    (root / "pipelines/c.py").write_text("Y = 3\n")
    assert version("pipelines.a") == before, "c is not reached from a"
    (root / "pipelines/b.py").write_text("X = 2\n")
    after_b = version("pipelines.a")
    assert after_b != before
    (root / "pipelines/queries/q.sql").write_text("SELECT 2\n")
    assert version("pipelines.a") != after_b


def test_a_package_that_picks_modules_by_name_reaches_all_of_them_and_their_data(tree):
    root, version = tree
    reached = {p.relative_to(root).as_posix() for p in cv.reached_files("pipelines.uses_sub")}
    assert {"pipelines/sub/site_x.py", "pipelines/sub/data/site.xml", "pipelines/__init__.py"} <= reached
    assert "pipelines/c.py" not in reached and "pipelines/queries/q.sql" in reached
    before = version("pipelines.uses_sub")
    (root / "pipelines/sub/data/site.xml").write_text("<net version='2'/>\n")
    assert version("pipelines.uses_sub") != before


def test_relative_imports_are_read_as_the_modules_they_name(tree):
    root, version = tree
    reached = {p.relative_to(root).as_posix() for p in cv.reached_files("pipelines.rel")}
    assert {"pipelines/b.py", "pipelines/c.py", "pipelines/rel.py"} <= reached
    before = version("pipelines.rel")
    (root / "pipelines/c.py").write_text("Y = 4\n")
    assert version("pipelines.rel") != before


def test_wrapped_imports_are_read_and_prose_that_starts_like_one_is_not(tree):
    assert cv.imports_of(tree[0] / "pipelines/wrapped.py") == {"pipelines.b", "pipelines.b.X", "pipelines.c", "os"}


def test_a_name_outside_the_project_has_no_version(tree):
    with pytest.raises(ValueError, match="not a module of this project"):
        cv.module_code_version("os")


def test_each_group_reaches_its_own_code_and_not_the_later_stages():
    for f in CACHED:
        f.cache_clear()
    ingest = {p.relative_to(REPO_ROOT).as_posix() for p in cv.reached_files("ilsg_assets.defs.ingest.assets")}
    assert "pipelines/drops/ingest.py" in ingest and "pipelines/citysim.py" in ingest
    assert any(p.startswith("pipelines/sites/sumo/university_alafaya/") for p in ingest)
    assert not any(p.startswith(("models/", "pipelines/simulation/", "warehouse/")) for p in ingest)
    mdp = {p.relative_to(REPO_ROOT).as_posix() for p in cv.reached_files("ilsg_assets.defs.mdp.assets")}
    assert "pipelines/drops/mdp.py" in mdp and not any(p.startswith("pipelines/simulation/") for p in mdp)
    report = {p.relative_to(REPO_ROOT).as_posix() for p in cv.reached_files("ilsg_assets.defs.reports.assets")}
    assert not any(p.startswith("warehouse/") for p in report), "a warehouse query marks the warehouse alone"
    house = {p.relative_to(REPO_ROOT).as_posix() for p in cv.reached_files("ilsg_assets.defs.warehouse.assets")}
    assert "warehouse/schema/50_evaluation.sql" in house and "warehouse/queries/robustness.sql" in house
