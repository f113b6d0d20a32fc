"""The layers hold (docs/architecture.md), read from the source, not from opinions: contracts →
models → stages → the Dagster layer and the CLI."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from pipelines.code_versions import imports_of as _imports

ROOT = Path(__file__).resolve().parents[1]
#: The stages in `pipelines/`; every other module there is a shared contract.
STAGES = ("drops", "simulation", "evaluation", "learning", "experiments", "reports")
#: What models/ may never import: a stage, or a simulator.
SIMULATORS = ("libsumo", "traci", "sumolib", "gymnasium", "casadi")


def _modules(package: str) -> list[Path]:
    return sorted(p for p in (ROOT / package).rglob("*.py"))


def _stage_imports(path: Path) -> set[str]:
    return {m for m in _imports(path) for s in STAGES if m == f"pipelines.{s}" or m.startswith(f"pipelines.{s}.")}


@pytest.mark.parametrize("path", _modules("models"), ids=lambda p: p.name)
def test_models_import_the_contracts_and_torch_never_a_stage_or_a_simulator(path):
    imported = _imports(path)
    assert not _stage_imports(path), f"{path.relative_to(ROOT)} imports a stage: {_stage_imports(path)}"
    assert not {m for m in imported if m.split(".")[0] in SIMULATORS}, path


def test_the_contracts_at_the_root_of_pipelines_import_no_stage():
    contracts = [p for p in (ROOT / "pipelines").glob("*.py")] + _modules("pipelines/sites")
    for path in contracts:
        assert not _stage_imports(path), f"{path.relative_to(ROOT)} (a contract) imports {_stage_imports(path)}"


def test_no_dagster_below_the_dagster_layer():
    for package in ("pipelines", "models", "warehouse"):
        for path in _modules(package):
            assert not {m for m in _imports(path) if m.split(".")[0] == "dagster"}, path


def test_the_stages_flow_one_way():
    """Simulation below evaluation below learning and experiments; reports below experiments."""
    below = {"drops": set(), "simulation": set(), "reports": set(), "evaluation": {"simulation"},
             "learning": {"drops", "simulation", "evaluation"},
             "experiments": {"drops", "simulation", "evaluation", "learning", "reports"}}
    for stage, allowed in below.items():
        for path in _modules(f"pipelines/{stage}"):
            used = {m.split(".")[1] for m in _stage_imports(path)} - {stage}
            assert used <= allowed, f"{path.relative_to(ROOT)} ({stage}) imports {used - allowed}"


def test_dagster_asset_functions_are_short():
    """An asset body reads its inputs, calls one function, returns the output with metadata."""
    for path in _modules("ilsg_assets/defs"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                lines = node.end_lineno - node.lineno + 1
                assert lines <= 40, f"{path.relative_to(ROOT)}:{node.lineno} {node.name} has {lines} lines"


def test_nothing_is_looked_up_by_a_name_built_from_a_string():
    for package in ("pipelines", "models", "warehouse", "ilsg_assets", "ilsg_cli"):
        for path in _modules(package):
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.Call) and getattr(node.func, "id", None) == "getattr" and len(node.args) > 1:
                    assert not isinstance(node.args[1], ast.JoinedStr), f"{path.relative_to(ROOT)}:{node.lineno}"


def test_an_experiment_never_reads_an_alias_the_graph_hands_it_the_champion():
    for path in _modules("pipelines/experiments"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Attribute):
                assert node.attr != "aliases", f"{path.relative_to(ROOT)}:{node.lineno} reads the registry's aliases"
