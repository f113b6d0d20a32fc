"""What code computed a result: a sha256 of all of it (`code_fingerprint`, for "were these results
computed by this checkout"), and each asset's code version, a sha256 of the project code its module
reaches (`module_code_version`), so that Dagster's UI marks an asset "unsynced (code version
changed)" exactly when code it runs has changed — not a drop's ingest after a change to TD3.

An asset's version covers the modules its defining module imports, transitively (imports at the
top or inside functions, as `imports_of` reads them), plus what those packages read that is not
Python: the SQL and SUMO XML files beside them. A package that picks its modules by name at run time
(`importlib`, as `pipelines.sites` picks a site) counts all of its modules as imported. This can
only over-count (a module imported but not run), never miss code an asset calls.
"""

from __future__ import annotations

import ast
import hashlib
from collections.abc import Iterable
from functools import cache
from pathlib import Path

from pipelines.paths import REPO_ROOT

#: What results depend on: the packages' code, SQL and the sites' SUMO sources (not the README).
CODE_DIRS = ("pipelines", "models", "warehouse", "ilsg_assets", "ilsg_cli")
CODE_SUFFIXES = (".py", ".sql", ".xml")


def _sha256_of(files: Iterable[Path]) -> str:
    """16 hex digits of a sha256 over the files, each by its path (from the checkout) and bytes."""
    h = hashlib.sha256()
    for path in files:
        h.update(path.relative_to(REPO_ROOT).as_posix().encode() + b"\0" + path.read_bytes() + b"\0")
    return h.hexdigest()[:16]


def code_fingerprint() -> str:
    """A sha256 of the code under `CODE_DIRS`: unlike the commit, a change to the docs alone
    leaves it, and uncommitted changes move it."""
    return _sha256_of(path for folder in CODE_DIRS for path in sorted((REPO_ROOT / folder).rglob("*"))
                      if path.suffix in CODE_SUFFIXES and "__pycache__" not in path.parts and path.is_file())


def _statements(body: list[ast.stmt]):
    """The statements of a body and of every block in it (imports are statements: no need to
    visit the expressions, which are most of a module's nodes). Parsing the ~100 modules an asset
    reaches is most of the 0.2-0.3 s this module adds to loading the definitions (about 6 s): a
    scan of the lines that start like an import would be faster but reads code examples in
    docstrings as imports, which the layering test (`tests/test_architecture.py`) must not."""
    for node in body:
        yield node
        for block in ("body", "orelse", "finalbody", "handlers", "cases"):
            inner = getattr(node, block, None)
            if isinstance(inner, list):
                yield from _statements(inner)


@cache
def imports_of(path: Path) -> frozenset[str]:
    """Every module a file names in an import, at its top or inside a function (with the imported
    names as `module.name`, since `from package import module` imports a module)."""
    out = set()
    for node in _statements(ast.parse(path.read_text(), str(path)).body):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            module = _absolute(path, node.level, node.module) if node.level else node.module
            if module:
                out.add(module)
                out |= {f"{module}.{a.name}" for a in node.names}
    return frozenset(out)


def _absolute(path: Path, level: int, module: str | None) -> str | None:
    """The module a relative import (`from ..x import y` in `path`) names; None outside the checkout."""
    try:
        package = list(path.resolve().relative_to(REPO_ROOT.resolve()).parts[:-1])
    except ValueError:
        return None
    base = package[:len(package) - (level - 1)] if level > 1 else package
    return ".".join(base + ([module] if module else [])) or None


@cache
def module_file(module: str) -> Path | None:
    """The file of one of the project's modules (a package's `__init__.py`), None when it is not ours."""
    if module.split(".")[0] not in CODE_DIRS:
        return None
    base = REPO_ROOT.joinpath(*module.split("."))
    for candidate in (base / "__init__.py", base.with_suffix(".py")):
        if candidate.is_file():
            return candidate
    return None


def _submodules(package_dir: Path) -> set[str]:
    return {".".join(p.relative_to(REPO_ROOT).with_suffix("").parts[:-1] if p.name == "__init__.py"
                     else p.relative_to(REPO_ROOT).with_suffix("").parts)
            for p in package_dir.rglob("*.py") if "__pycache__" not in p.parts}


def _data_files(package_dir: Path) -> list[Path]:
    """The package's non-Python code files (SQL, XML), in folders that are not packages of their own."""
    out = []
    for path in package_dir.rglob("*"):
        if not path.is_file() or path.suffix == ".py" or path.suffix not in CODE_SUFFIXES:
            continue
        between = path.parent.relative_to(package_dir).parts
        if not any((package_dir.joinpath(*between[:i + 1]) / "__init__.py").is_file() for i in range(len(between))):
            out.append(path)
    return out


@cache
def reached_files(module: str) -> tuple[Path, ...]:
    """The project files `module` reaches: its own, those of every project module it imports,
    transitively (with their parent packages' `__init__.py`, which Python runs first), and the
    packages' SQL and XML."""
    seen: set[str] = set()
    todo = [module]
    while todo:
        name = todo.pop()
        if name in seen or module_file(name) is None:
            continue
        seen.add(name)
        path = module_file(name)
        parts = name.split(".")
        todo += [".".join(parts[:i]) for i in range(1, len(parts))]
        todo += [m for m in imports_of(path) if module_file(m) is not None]
        if path.name == "__init__.py" and "importlib" in imports_of(path):
            todo += sorted(_submodules(path.parent))
    files = {module_file(name) for name in seen}
    for name in seen:
        if module_file(name).name == "__init__.py":
            files |= set(_data_files(module_file(name).parent))
    return tuple(sorted(files))


@cache
def module_code_version(module: str) -> str:
    """A sha256 (16 hex digits) of the files `module` reaches, each by its path and bytes."""
    files = reached_files(module)
    if not files:
        raise ValueError(f"{module!r} is not a module of this project ({', '.join(CODE_DIRS)})")
    return _sha256_of(files)
