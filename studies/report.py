"""A study's report: Markdown with its tables, PNG plots (matplotlib, ``pip install
'flinglab[report]'``; without it the report says the plots were skipped), a CSV per table of
aggregated numbers, and the claims table.

Everything written here is a function of the study's sessions only (no clock, no host, no session
ids), so a study restarted after a kill, or run on another number of workers or on Ray, writes the
same files.  Run times and where each run executed go to ``run.json`` beside the report instead.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

VERDICTS = {True: "yes", False: "no", None: "undecided"}


@dataclass
class Table:
    title: str
    columns: Sequence[str]
    rows: list[Sequence[Any]]
    formats: Sequence[str | None] = ()  # per column: a format spec for numbers, e.g. ".1%"
    csv_name: str | None = None  # also written as <csv_name>.csv (raw numbers)
    note: str = ""


@dataclass
class Plot:
    filename: str
    caption: str
    draw: Callable[[Any], None]  # draws on a matplotlib Figure


@dataclass
class Claim:
    claim: str
    paper: str
    twin: str
    holds: bool | None  # None: the data cannot decide (e.g. one seed where a test needs two)
    significant: str = ""  # what the test says, e.g. "p = 0.03 (Welch)"


@dataclass
class StudyReport:
    name: str
    title: str
    paper_ref: str
    setup: list[str]
    sections: list[tuple[str, list[Table | Plot | str]]] = field(default_factory=list)
    claims: list[Claim] = field(default_factory=list)


def fmt(value: Any, spec: str | None = None) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "–"
    if spec and isinstance(value, int | float) and not isinstance(value, bool):
        return format(value, spec)
    return str(value)


def pct(x: float, digits: int = 1) -> str:
    return fmt(x * 100 if x is not None and not math.isnan(x) else math.nan, f".{digits}f") + (
        " %" if x is not None and not math.isnan(x) else "")


def p_text(p: float) -> str:
    """A p-value for the claims table ("n/a" where a side had fewer than two values)."""
    return "n/a" if p != p else f"{p:.2g}"


def _csv_value(v: Any) -> Any:
    if isinstance(v, float):
        return "" if math.isnan(v) else f"{v:.6g}"
    return v


def table_markdown(t: Table) -> str:
    formats = list(t.formats) + [None] * (len(t.columns) - len(t.formats))
    lines = [f"**{t.title}**", "", "| " + " | ".join(t.columns) + " |",
             "|" + "|".join(" --- " for _ in t.columns) + "|"]
    for row in t.rows:
        lines.append("| " + " | ".join(fmt(v, f) for v, f in zip(row, formats, strict=True)) + " |")
    if t.note:
        lines += ["", t.note]
    return "\n".join(lines)


def claims_table(claims: Sequence[Claim]) -> Table:
    return Table("Claims", ("paper's claim", "paper", "twin", "reproduced", "test"),
                 [(c.claim, c.paper, c.twin, VERDICTS[c.holds], c.significant or "–") for c in claims],
                 csv_name="claims")


def write_report(report: StudyReport, out_dir: Path) -> Path:
    """Write ``report.md``, the CSVs and the plots into ``out_dir``; returns the Markdown file."""
    out_dir.mkdir(parents=True, exist_ok=True)
    plt = _pyplot()
    parts = [f"# {report.title}", "", f"Paper: {report.paper_ref}", "", "## Setup", ""]
    parts += [f"- {line}" for line in report.setup]
    parts += ["", "## Claims", "", table_markdown(claims_table(report.claims)), ""]
    tables = [claims_table(report.claims)]
    for heading, items in report.sections:
        parts += [f"## {heading}", ""]
        for item in items:
            if isinstance(item, Table):
                parts += [table_markdown(item), ""]
                tables.append(item)
            elif isinstance(item, Plot):
                if plt is None:
                    parts += [f"*(plot {item.filename} skipped: matplotlib is not installed; "
                              "pip install 'flinglab[report]')*", ""]
                    continue
                fig = plt.figure(figsize=(7.5, 4.2), dpi=110)
                try:
                    item.draw(fig)
                    fig.tight_layout()
                    (out_dir / "plots").mkdir(exist_ok=True)
                    fig.savefig(out_dir / "plots" / item.filename, metadata={"Software": None})
                finally:
                    plt.close(fig)
                parts += [f"![{item.caption}](plots/{item.filename})", "", f"*{item.caption}*", ""]
            else:
                parts += [item, ""]
    for t in tables:
        if t.csv_name:
            buf = io.StringIO()
            w = csv.writer(buf, lineterminator="\n")
            w.writerow(t.columns)
            w.writerows([[_csv_value(v) for v in row] for row in t.rows])
            (out_dir / f"{t.csv_name}.csv").write_text(buf.getvalue())
    path = out_dir / "report.md"
    path.write_text("\n".join(parts).rstrip() + "\n")
    return path


def _pyplot():
    try:
        import matplotlib
    except ImportError:
        return None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt
