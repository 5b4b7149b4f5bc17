"""The paper diff: the paper's figures beside the derived ones, cell by cell.

    PaperDiff(kernels, figures, puma_rows, puma_kernels)
        kernels       {name: CostedKernel}   the catalogue, compiled
        figures       [parallel.Figure]      the parallel columns, derived
        puma_rows     [(component, Counts)]  the Puma IK cost, per component
      -> cells() -> [Cell(table, section, operation, representation, normalized,
                          quantity, paper, derived, verdict, reason, kernel, ...)]
      -> Markdown (report.md) or JSON

A cell's verdict is ``match``, ``better`` (fewer operations, processors or
cycles than the paper) or ``worse``. Every cell that differs carries a reason:
one recorded in ``data/reasons.toml``, or, for a parallel figure the scheduler
beats, how it does (the schedule, whether it is proved optimal, and the error
of the schedule run on the simulator).
"""

from __future__ import annotations

import json
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from importlib import resources

from spatialgen.cost import Counts
from spatialgen.emit.base import CostedKernel, render_template
from spatialgen.paper import SUMMARY_KERNELS, TEXT_KERNELS, paper_tables
from spatialgen.parallel import Figure
from spatialgen.verify import TOLERANCE

SEQUENTIAL = ("mul", "add", "sqrt")
PUMA = ("mul", "add", "sqrt", "trig")
VERDICTS = ("match", "better", "worse")


@dataclass(frozen=True)
class Cell:
    table: str  # "summary" (Sec. 4.4), "text" (running text) or "puma_ik" (Sec. 5)
    section: str
    operation: str
    representation: str
    normalized: bool
    quantity: str  # mul, add, sqrt, trig, procs or cycles
    paper: int
    derived: int
    verdict: str
    reason: str
    kernel: str
    # parallel cells only: the exact optimum (critical path), the fewest
    # processors reaching it, the fused schedule of a normalized operation, and
    # whether every schedule behind the cell is proved optimal
    optimum: int | None = None
    optimum_procs: int | None = None
    fused_cycles: int | None = None
    proved: bool | None = None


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


def _how(f: Figure, quantity: str) -> str:
    """How a derived parallel figure beats the paper's, as the scheduler found it."""
    proof = "proved optimal" if f.proved else "not proved optimal"
    stages = "two stages, cycles added (Sec. 4.3.4); " if f.normalized else ""
    if quantity == "cycles":
        text = (f"{stages}the exact schedule on {f.paper_procs} processors takes {f.cycles} "
                f"cycles ({proof})")  # fmt: skip
    else:
        text = (f"{stages}{f.procs} processors already reach "
                f"{max(f.paper_cycles, f.optimum)} cycles (fewest found by the exact scheduler)")
    return f"{text}; simulated against the reference within {TOLERANCE:g}"


@dataclass(frozen=True)
class PaperDiff:
    kernels: Mapping[str, CostedKernel]
    figures: Sequence[Figure]
    puma_rows: Sequence[tuple[str, Counts]]

    def cells(self) -> list[Cell]:
        """Every cell: sequential, parallel and Puma, in the paper's order."""
        reasons = recorded_reasons()
        tables = paper_tables()
        cells: list[Cell] = []

        def add(table: str, section: str, op: str, rep: str, norm: bool, quantity: str,
                paper: int, derived: int, kernel: str, figure: Figure | None = None) -> None:
            verdict = _verdict(paper, derived)
            reason = "" if verdict == "match" else reasons.get((table, op, rep, norm, quantity), "")
            if figure is not None and verdict == "better":
                reason = "; ".join(r for r in (reason, _how(figure, quantity)) if r)
            extra = {}
            if figure is not None:
                extra = {"optimum": figure.optimum, "optimum_procs": figure.optimum_procs,
                         "fused_cycles": figure.fused_cycles, "proved": figure.proved}
            cells.append(Cell(table, section, op, rep, norm, quantity, paper, derived, verdict,
                              reason, kernel, **extra))  # type: ignore[arg-type]

        for row in tables["summary"]:
            for rep in ("HT", "QV"):
                kernel = SUMMARY_KERNELS[(row["operation"], row["normalized"], rep)]
                counts = self.kernels[kernel].paper.as_dict()
                for q in SEQUENTIAL:
                    add("summary", "4.4", row["operation"], rep, row["normalized"], q,
                        row[rep.lower()][q], counts[q], kernel)
        for row in tables["text"]:
            if "procs" not in row:
                rep, kernel = TEXT_KERNELS[row["what"]]
                counts = self.kernels[kernel].paper.as_dict()
                for q in SEQUENTIAL:
                    if q in row:
                        add("text", row["section"], row["what"], rep, False, q, row[q],
                            counts[q], kernel)
        for f in self.figures:
            add(f.table, f.section, f.operation, f.representation, f.normalized, "procs",
                f.paper_procs, f.procs, f.kernel, f)
            add(f.table, f.section, f.operation, f.representation, f.normalized, "cycles",
                f.paper_cycles, f.cycles, f.kernel, f)
        derived = dict(self.puma_rows)
        for row in tables["puma_ik"]:
            counts = derived[row["component"]].as_dict()
            for q in PUMA:
                add("puma_ik", "5", row["component"], "QV", False, q, row[q], counts[q],
                    "puma_ik")
        return cells


def _mark(c: Cell) -> str:
    return str(c.derived) if c.verdict == "match" else f"{c.paper} -> {c.derived} ({c.verdict})"


def _grid(cells: Sequence[Cell], quantities: Sequence[str]) -> list[tuple[str, str, list[str]]]:
    """Rows of the Sec. 4.4 table: (operation, norm, marks for HT then QV)."""
    marks: dict[tuple[str, bool], dict[tuple[str, str], str]] = {}
    for c in cells:
        if c.table == "summary" and c.quantity in quantities:
            marks.setdefault((c.operation, c.normalized), {})[c.representation, c.quantity] = (
                _mark(c)
            )
    return [
        (op, "yes" if norm else "-", [m[r, q] for r in ("HT", "QV") for q in quantities])
        for (op, norm), m in marks.items()
    ]


def render_report(diff: PaperDiff) -> str:
    """``report.md``: the paper's tables beside the derived figures."""
    cells = diff.cells()
    parallel = [c for c in cells if c.quantity in ("procs", "cycles")]
    return render_template(
        "report",
        "report.md.jinja",
        "<!--",
        " -->",
        sequential=_grid(cells, SEQUENTIAL),
        parallel=_grid(cells, ("procs", "cycles")),
        text_cells=[c for c in cells if c.table == "text"],
        figures=list(diff.figures),
        puma=[c for c in cells if c.table == "puma_ik"],
        differing=[c for c in cells if c.verdict != "match"],
        counts={v: sum(c.verdict == v for c in cells) for v in VERDICTS},
        parallel_count=len(parallel),
        total=len(cells),
        tolerance=f"{TOLERANCE:g}",
    )


def report_json(diff: PaperDiff) -> str:
    """The same cells as data: a JSON list of objects."""
    return json.dumps([asdict(c) for c in diff.cells()], indent=2) + "\n"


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
