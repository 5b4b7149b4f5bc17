"""The paper diff: the paper's figures beside the derived ones, cell by cell.

    paper.toml (the paper's tables)  +  {kernel name: CostedKernel}
        -> [Cell(table, operation, representation, normalized, quantity,
                 paper, derived, verdict, reason, kernel)]
        -> Markdown (report.md) or JSON

A cell's verdict is ``match``, ``better`` (fewer operations than the paper) or
``worse``. Every cell that differs carries a reason from ``reasons.toml``.
"""

from __future__ import annotations

import json
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from importlib import resources
from typing import Any

from spatialgen.emit.base import CostedKernel, render_template

SEQUENTIAL = ("mul", "add", "sqrt")

# The catalogue kernel that reproduces each row of the paper's tables.
SUMMARY_KERNELS: dict[tuple[str, bool, str], str] = {
    (op, norm, rep): f"{rep.lower()}_{name}{'_normalized' if norm else ''}"
    for op, name in (
        ("spatial_transform", "apply"),
        ("composition", "compose"),
        ("inverse", "inverse"),
    )
    for norm in (False, True)
    for rep in ("HT", "QV")
}
TEXT_KERNELS: dict[str, tuple[str, str]] = {
    "quaternion rotation of a vector, Eq. (20)": ("QV", "quat_rotate"),
    "quaternion multiplication, Eq. (6)": ("QV", "quat_mul"),
    "recover n = o x a of a stored transform": ("HT", "ht_to_mat34"),
    "rotational matrix normalization, five-step procedure": ("HT", "ht_normalize"),
    "quaternion normalization, Eq. (33)": ("QV", "quat_normalize"),
}


@dataclass(frozen=True)
class Cell:
    table: str  # "summary" (Sec. 4.4) or "text" (figures in the running text)
    section: str
    operation: str
    representation: str
    normalized: bool
    quantity: str
    paper: int
    derived: int
    verdict: str
    reason: str
    kernel: str


def paper_tables() -> dict[str, Any]:
    """The paper's figures (a checked transcription, shipped with the package)."""
    text = resources.files("spatialgen.data").joinpath("paper.toml").read_text("utf-8")
    return tomllib.loads(text)


def recorded_reasons() -> dict[tuple[str, str, str, bool, str], str]:
    text = resources.files("spatialgen.data").joinpath("reasons.toml").read_text("utf-8")
    out = {}
    for r in tomllib.loads(text).get("reason", []):
        key = (r["table"], r["operation"], r["representation"], r.get("normalized", False),
               r["quantity"])  # fmt: skip
        out[key] = r["reason"]
    return out


def _verdict(paper: int, derived: int) -> str:
    if derived == paper:
        return "match"
    return "better" if derived < paper else "worse"


def sequential_cells(kernels: Mapping[str, CostedKernel]) -> list[Cell]:
    """Cells of the Sec. 4.4 sequential columns and of the text figures."""
    tables = paper_tables()
    reasons = recorded_reasons()
    cells: list[Cell] = []

    def add(table: str, section: str, op: str, rep: str, norm: bool, figures: dict[str, int],
            kernel: str) -> None:  # fmt: skip
        counts = kernels[kernel].paper.as_dict()
        for q in SEQUENTIAL:
            if q not in figures:
                continue
            paper, derived = figures[q], counts[q]
            verdict = _verdict(paper, derived)
            reason = "" if verdict == "match" else reasons.get((table, op, rep, norm, q), "")
            cells.append(Cell(table, section, op, rep, norm, q, paper, derived, verdict, reason,
                              kernel))  # fmt: skip

    for row in tables["summary"]:
        for rep in ("HT", "QV"):
            kernel = SUMMARY_KERNELS[(row["operation"], row["normalized"], rep)]
            add("summary", "4.4", row["operation"], rep, row["normalized"], row[rep.lower()],
                kernel)  # fmt: skip
    for row in tables["text"]:
        if row["what"] in TEXT_KERNELS:
            rep, kernel = TEXT_KERNELS[row["what"]]
            add("text", row["section"], row["what"], rep, False, row, kernel)
    return cells


def render_report(kernels: Mapping[str, CostedKernel]) -> str:
    """``report.md``: the paper's Sec. 4.4 table and text figures beside ours."""
    cells = sequential_cells(kernels)
    grid: dict[tuple[str, bool], dict[str, str]] = {}
    for c in cells:
        if c.table != "summary":
            continue
        mark = str(c.derived) if c.verdict == "match" else f"{c.paper} -> {c.derived} ({c.verdict})"
        grid.setdefault((c.operation, c.normalized), {})[f"{c.representation}_{c.quantity}"] = mark
    summary = [
        (op, "yes" if norm else "-", [marks[f"{r}_{q}"] for r in ("HT", "QV") for q in SEQUENTIAL])
        for (op, norm), marks in grid.items()
    ]
    counts = {v: sum(c.verdict == v for c in cells) for v in ("match", "better", "worse")}
    return render_template(
        "report",
        "report.md.jinja",
        "<!--",
        " -->",
        summary=summary,
        text_cells=[c for c in cells if c.table == "text"],
        differing=[c for c in cells if c.verdict != "match"],
        counts=counts,
        total=len(cells),
    )


def report_json(kernels: Mapping[str, CostedKernel]) -> str:
    """The same cells as data: a JSON list of objects."""
    return json.dumps([asdict(c) for c in sequential_cells(kernels)], indent=2) + "\n"


def catalogue_listing(kernels: Sequence[CostedKernel], convention: str) -> str:
    """``ops.md``: every operation of a build with its signature and counts."""
    header = ["Kernel", "Signature", "Paper section", "Cost (paper convention)"]
    if convention != "paper":
        header.append(f"Cost ({convention} convention)")
    rows = []
    for ck in kernels:
        row = [f"`{ck.kernel.name}`", _signature(ck), ck.kernel.section or "-", ck.paper.summary()]
        if convention != "paper":
            row.append(ck.counts.summary())
        rows.append(row)
    return render_template("report", "ops.md.jinja", "<!--", " -->", header=header, rows=rows)


def _signature(ck: CostedKernel) -> str:
    k = ck.kernel
    ins = ", ".join(f"{p.name}: {p.layout.name}" for p in k.inputs)
    outs = ", ".join(f"{p.name}: {p.layout.name}" for p in k.outputs)
    return f"`{k.name}({ins}) -> {outs}`"
