"""The report as a document: a `Section` per experiment, the experiment directory it reads,
the builder that writes a section's figures and tables, and `report.md` joining the sections.

A section writes its figures and tables into its own folder (`reports/e1_methods/`), atomically;
its Markdown links them relative to the report folder above it (`reports/`), where
`write_report` puts `report.md`, so the page opens with its images; `Section.markdown_inline()`
embeds them for the Dagster UI instead.
"""

from __future__ import annotations

import base64
import json
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import polars as pl

from pipelines.atomic import write_atomic, write_text_atomic


@dataclass
class Section:
    """One part of the report: Markdown (image links relative to `root`), figures, tables."""

    key: str
    title: str
    markdown: str
    figures: dict[str, Path]
    tables: dict[str, pl.DataFrame]
    #: What the inputs did not allow to show, in words (also listed at the end of `markdown`).
    gaps: list[str] = field(default_factory=list)
    #: The report folder the links in `markdown` are relative to.
    root: Path = Path(".")

    def links(self) -> dict[str, Path]:
        """Each figure's link as `markdown` writes it → its file."""
        return {Path(os.path.relpath(p, self.root)).as_posix(): p for p in self.figures.values()}

    def markdown_inline(self) -> str:
        """`markdown` with the figures embedded as data URIs: what the Dagster UI shows as metadata."""
        out = self.markdown
        for link, path in self.links().items():
            data = base64.b64encode(Path(path).read_bytes()).decode()
            out = out.replace(f"]({link})", f"](data:image/png;base64,{data})")
        return out


@dataclass
class Experiment:
    """An experiment directory as `write_evaluation` and the experiment assets leave it."""

    name: str
    path: Path
    run: dict
    gaps: list[str]

    @classmethod
    def open(cls, exp_dir: Path) -> "Experiment":
        path = Path(exp_dir)
        if not path.is_dir():
            raise FileNotFoundError(f"experiment directory {path} does not exist")
        gaps, run = [], {}
        run_file = path / "run.json"
        if run_file.exists():
            run = json.loads(run_file.read_text())
        else:
            gaps.append(f"{run_file} is missing: the run's profile, scenario and model versions are unknown")
        return cls(str(run.get("experiment") or path.name), path, run, gaps)

    def read(self, table: str, columns: Sequence[str] | None = None, where: pl.Expr | None = None) -> pl.DataFrame | None:
        """`<table>.parquet`, only `columns` (those present) and rows matching `where`; None (and a gap) if missing."""
        lf = self.scan(table, columns, where)
        return None if lf is None else lf.collect()

    def scan(self, table: str, columns: Sequence[str] | None = None, where: pl.Expr | None = None) -> pl.LazyFrame | None:
        """`read` left lazy, for a table too large to hold whole (a paper-size run's steps): what
        `metrics.summarize` reads one method × scenario at a time."""
        file = self.path / f"{table}.parquet"
        if not file.exists():
            self.gaps.append(f"{file.name} is missing from {self.path}")
            return None
        lf = pl.scan_parquet(file, glob=False)  # paths are literal (a data root may hold `[`, `*`, `?`)
        if where is not None:
            lf = lf.filter(where)
        if columns is not None:
            names = lf.collect_schema().names()
            lf = lf.select([c for c in columns if c in names])
        return lf


class Builder:
    """Collects a section's Markdown, writes its figures and tables into `out_dir`, links them
    relative to `report_dir` (default: the folder above `out_dir`)."""

    def __init__(self, key: str, title: str, out_dir: Path, report_dir: Path | None = None,
                 gaps: list[str] | None = None):
        self.key, self.title = key, title
        self.dir = Path(out_dir)
        self.root = Path(report_dir) if report_dir is not None else self.dir.parent
        self.parts: list[str] = []
        self.figures: dict[str, Path] = {}
        self.tables: dict[str, pl.DataFrame] = {}
        self.gaps = gaps if gaps is not None else []

    def text(self, md: str) -> None:
        if md:
            self.parts.append(md)

    def figure(self, name: str, png: bytes, caption: str, alt: str) -> None:
        path = write_atomic(self.dir / f"{name}.png", lambda tmp: tmp.write_bytes(png))
        self.figures[name] = path
        self.parts.append(f"![{alt}]({self._link(path)})\n\n*{caption}*")

    def table(self, name: str, df: pl.DataFrame, md: str | None = None) -> None:
        """Keep the table, write it as CSV beside the figures (the numbers behind them), show `md`."""
        self.tables[name] = df
        path = write_atomic(self.dir / f"{name}.csv", lambda tmp: df.write_csv(tmp))
        if md:
            self.parts.append(md + f"\n\nAll columns: [`{self._link(path)}`]({self._link(path)}).")

    def _link(self, path: Path) -> str:
        return Path(os.path.relpath(path, self.root)).as_posix()

    def gap(self, text: str) -> None:
        self.gaps.append(text)

    def section(self) -> Section:
        md = "\n\n".join(self.parts)
        if self.gaps:
            md += "\n\n**Gaps** (what these inputs could not show):\n\n" + "\n".join(f"- {g}" for g in self.gaps)
        return Section(self.key, self.title, md + "\n", self.figures, self.tables, self.gaps, self.root)


_LINK = re.compile(r"\]\(([^)#:]+\.(?:png|csv))\)")


def write_report(sections: list[Section], out_dir: Path, header: dict) -> Path:
    """`out_dir/report.md` (atomically): a header, how to read it, a table of contents, the sections.

    Links are rewritten relative to `out_dir` where a section was built for another folder.
    """
    out_dir = Path(out_dir)
    lines = ["# ilsg — evaluation report", ""]
    if header:
        lines += [f"- **{k.replace('_', ' ')}**: {v}" for k, v in header.items()] + [""]
    lines += [
        "Learned speed guidance at a signalized intersection, evaluated in SUMO, experiment by experiment as "
        "in the paper's section 5 (`shared/paper/speed-guidance-crr.txt`). Each section says which run it "
        "reads; its figures (PNG) and tables (CSV) are in the folder named after it, beside this page. Numbers are means "
        "over seeds with 95 % t-intervals in brackets (no interval where there is one seed). The paper's "
        "values are shown beside ours for reference only: its network, demand and data differ from ours. "
        "Metric definitions: `pipelines/metrics.py` and the README.",
        "", "## Contents", ""]
    lines += [f"- [{s.title}](#{s.key})" for s in sections] + [""]
    for s in sections:
        md = s.markdown
        if Path(s.root).resolve() != out_dir.resolve():
            md = _LINK.sub(lambda m: "](" + Path(os.path.relpath(Path(s.root) / m.group(1), out_dir)).as_posix() + ")", md)
        lines += [f'<a id="{s.key}"></a>', "", f"## {s.title}", "", md.rstrip(), ""]
    return write_text_atomic(out_dir / "report.md", "\n".join(lines))
