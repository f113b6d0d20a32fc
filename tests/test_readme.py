"""The README's commands are the code's: every `ilsg …` it shows names real subcommands and options,
every `make …` a Makefile target, every `ilsg sql --query NAME` a canned query. A newcomer copies
these lines; an option renamed in the code and not in the README fails here, not at their prompt."""

from __future__ import annotations

import re
from pathlib import Path

import click
import pytest

from ilsg_cli.main import cli
from warehouse.query import canned_queries

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
#: Code spans (a table's escaped pipes unescaped), then the lines of the fenced blocks, their
#: trailing `# comments` dropped.
SPANS = [s.replace("\\|", "|").strip() for s in re.findall(r"`([^`\n]+)`", README)] + [
    line.split("  #")[0].strip() for block in re.findall(r"^```[a-z]*\n(.*?)^```", README, flags=re.M | re.S)
    for line in block.splitlines()]
ELIDED = "…"


def _ilsg_commands() -> list[str]:
    """Each `ilsg …` command line in the README's code spans (several per span where ' / ' joins them),
    with any leading `VAR=value` and `.venv/bin/` removed."""
    out = []
    for span in SPANS:
        for part in span.split(" / "):
            part = re.sub(r"^(?:export\s+)?(?:[A-Z_]+=\S+\s+)*(?:\.venv/bin/)?", "", part.strip())
            if part == "ilsg" or part.startswith("ilsg "):
                out.append(part)
    return out


def _problems(line: str) -> list[str]:
    """What in `line` the CLI does not have: an unknown subcommand under a group, an option that
    none of the commands on its path takes. Placeholders (`[--seeds 0,1]`, `crr|bc`, `…`) are
    skipped as values."""
    cmd: click.Command = cli
    chain = [cli]
    tokens = [t.strip("[](),;:") for t in line.split()[1:]]
    problems, i = [], 0
    while i < len(tokens):
        token = tokens[i]
        i += 1
        if not token or ELIDED in token:
            if isinstance(cmd, click.Group):
                return problems  # the README elided the subcommand: nothing below it to check
            continue
        if token.startswith("-"):
            name = token.split("=", 1)[0].rstrip(".")
            params = {o: p for c in chain for p in c.params for o in (*p.opts, *p.secondary_opts)}
            if name in ("-h", "--help"):
                continue
            if name not in params:
                problems.append(f"{line!r}: `{' '.join(c.name for c in chain)}` has no option {name}")
                continue
            p = params[name]
            takes_value = isinstance(p, click.Option) and not p.is_flag and p.nargs != 0 and "=" not in token
            if takes_value:
                i += 1
            continue
        if isinstance(cmd, click.Group):
            alternatives = token.split("/")  # `ilsg models list/show`
            if all(a in cmd.commands for a in alternatives):
                cmd = cmd.commands[alternatives[0]]
                chain.append(cmd)
            elif not token.isupper():  # DIR, REF, VERSION: a placeholder the README means the reader to fill
                problems.append(f"{line!r}: `{' '.join(c.name for c in chain)}` has no subcommand {token!r}")
                return problems
    return problems


def test_the_readme_shows_many_commands():
    # The parser finds the CLI table and the examples; a change in the README's markup that hid
    # them all would otherwise make the next test pass on nothing.
    lines = _ilsg_commands()
    assert len(lines) > 50
    assert any(line.startswith("ilsg sql") for line in lines) and any(" train " in f"{line} " for line in lines)


@pytest.mark.parametrize("line", sorted(set(_ilsg_commands())))
def test_every_ilsg_command_in_the_readme_exists_with_its_options(line):
    assert _problems(line) == []


def test_the_checker_catches_a_renamed_option_and_an_unknown_subcommand():
    assert _problems("ilsg train --algo crr --steps 10") == []
    assert _problems("ilsg --profile quick run --force") == []
    assert _problems("ilsg bench train --algo bcq --json") == []
    assert _problems("ilsg models list/show") == []
    assert "no subcommand 'list/shwo'" in _problems("ilsg models list/shwo")[0]
    assert "no option --stepz" in _problems("ilsg train --stepz 10")[0]
    assert "no subcommand 'trian'" in _problems("ilsg trian --steps 10")[0]
    assert "no option --json" in _problems("ilsg run --json")[0]


def test_every_make_target_in_the_readme_is_the_makefile_s():
    targets = set(re.findall(r"^([a-z][a-z-]*):", (ROOT / "Makefile").read_text(), flags=re.M))
    named = {m for span in SPANS for m in re.findall(r"(?:^|&& |; )make ([a-z][a-z-]*)", span)}
    assert {"run", "test"} <= named
    assert named <= targets, named - targets


def test_every_canned_query_the_readme_names_exists():
    named = set(re.findall(r"--query ([a-z_]+)", README))
    assert named and named <= set(canned_queries()), named - set(canned_queries())


def test_every_file_of_the_repository_the_readme_names_exists():
    # `tests/simulation/test_simulation.py::test_x` names the file; `<study>`/`*` are patterns.
    named = {m.rstrip(".,;:)").split("::")[0] for m in re.findall(
        r"(?<![\w/.])((?:tests|pipelines|models|docs|warehouse|deploy|ilsg_assets|ilsg_cli)/[\w./-]+)", README)}
    assert len(named) > 30
    missing = sorted(p for p in named if not (ROOT / p).exists())
    assert missing == [], missing
