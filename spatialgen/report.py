"""The paper diff: the paper's figures beside the derived ones, cell by cell.

    PaperDiff(kernels, figures, puma_rows, puma_kernels)
        kernels       {name: CostedKernel}   the catalogue, compiled
        figures       [parallel.Figure]      the parallel columns, derived
        puma_rows     [(component, Counts)]  the Puma IK cost, per component
        fma           [FmaRow]               every kernel in the paper form and the FMA form
      -> cells() -> [Cell(table, section, operation, representation, normalized,
                          quantity, paper, derived, verdict, reason, kernel, ...)]
      -> Markdown (report.md) or JSON

A cell's verdict is ``match``, ``better`` (fewer operations, processors or
cycles than the paper) or ``worse``. A parallel cell's derived figure is one
coordinate of an achievable (processors, cycles) pair, which the cell names
(``pair_procs``, ``pair_cycles``): the processors cell is the fewest processors
that reach the paper's cycles, the cycles cell the optimum on the paper's
processors, on the fewest processors that reach it. A parallel row, both cells,
counts once in the tally: better when one of its pairs dominates the paper's,
a match when its pair is the paper's, worse when none reaches the paper's.
Every cell that differs carries a reason: one recorded in ``data/reasons.toml``,
and for a parallel cell how the scheduler finds its pair.
"""

from __future__ import annotations

import json
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from importlib import resources

from spatialgen.cost import FMA, PAPER, UNFUSED, Counts
from spatialgen.emit.base import CostedKernel, render_template
from spatialgen.fuse import fma_form
from spatialgen.ik_costs import ARM_PROCESSORS, ArmIK
from spatialgen.paper import SUMMARY_KERNELS, TEXT_KERNELS, paper_tables
from spatialgen.parallel import Figure
from spatialgen.verify import TOLERANCE

SEQUENTIAL = ("mul", "add", "sqrt")
PUMA = ("mul", "add", "sqrt", "trig")
PARALLEL = ("procs", "cycles")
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
    # parallel cells only: the achievable (processors, cycles) pair the derived
    # figure is a coordinate of, the exact optimum (critical path), the fewest
    # processors reaching it, the fused schedule of a normalized operation, and
    # whether every schedule behind the cell is proved optimal
    optimum: int | None = None
    optimum_procs: int | None = None
    fused_cycles: int | None = None
    proved: bool | None = None
    pair_procs: int | None = None
    pair_cycles: int | None = None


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


def pair_verdict(paper: tuple[int, int], pair: tuple[int, int], at: int | None = None) -> str:
    """An achievable (processors, cycles) against the paper's, as a whole (``better``
    if it dominates the paper's, ``match`` if it is the paper's) or, for ``at`` 0 or 1,
    by that coordinate alone, the other being at most the paper's.

    Args:
        paper: the paper's (processors, cycles).
        pair: an achievable (processors, cycles).
        at: None for the pair as a whole, or the coordinate a cell states.
    """
    if any(p > q for p, q in zip(pair, paper, strict=True)):
        return "worse"
    if at is None:
        return "match" if pair == paper else "better"
    return _verdict(paper[at], pair[at])


def row_verdict(f: Figure) -> str:
    """A parallel row as a whole: the best verdict of the pairs it states (the best of
    its two cells' verdicts, as :func:`tally` counts it)."""
    verdicts = {pair_verdict((f.paper_procs, f.paper_cycles), pc) for pc in f.pairs}
    return next(v for v in ("better", "match", "worse") if v in verdicts)


def pair_text(f: Figure, pair: tuple[int, int]) -> str:
    """``5 cycles on 9``, or ``the paper's 6 cycles on 6`` where the cycles are the paper's."""
    procs, cycles = pair
    text = f"{cycles} cycles on {procs}"
    return f"the paper's {text}" if cycles == f.paper_cycles else text


def row_text(f: Figure) -> str:
    """A parallel row: its pairs where it matches, else ``paper -> pairs (verdict)``."""
    pairs = ", or ".join(pair_text(f, pc) for pc in f.pairs)
    verdict = row_verdict(f)
    if verdict == "match":
        return pairs
    return f"{f.paper_cycles} cycles on {f.paper_procs} -> {pairs} ({verdict})"


def _how(f: Figure, quantity: str) -> str:
    """How the scheduler finds the pair of a parallel cell that differs from the paper."""
    proof = "proved optimal" if f.proved else "not proved optimal"
    stages = "two stages, cycles added (Sec. 4.3.4); " if f.normalized else ""
    if quantity == "cycles":
        text = (f"{stages}{f.cycles} cycles on {f.cycles_procs} processors: the exact "
                f"schedule on the paper's {f.paper_procs} takes {f.cycles} cycles, and "
                f"{f.cycles_procs} is the fewest that do")  # fmt: skip
        cycles, doubled = f.cycles, f.doubled_cycles_procs
    else:
        reached = "the paper's" if f.procs_cycles == f.paper_cycles else "the optimum,"
        text = (f"{stages}{f.procs_cycles} cycles on {f.procs} processors: {f.procs} is the "
                f"fewest that reach {reached} {f.procs_cycles} cycles")  # fmt: skip
        cycles, doubled = f.paper_cycles, f.doubled_procs
    text += f" ({proof})"
    if f.doublings:  # the paper spends slots on its doublings; say what that costs here
        text += (f"; with the {f.doublings} doublings as operations (the paper's accounting) "
                 f"{doubled if doubled is not None else 'no number of'} processors reach "
                 f"{cycles} cycles")  # fmt: skip
    return f"{text}; simulated against the reference within {TOLERANCE:g}"


@dataclass(frozen=True)
class FmaRow:
    """One kernel's counts in both C forms: the paper form under the paper's convention
    and as run (divisions apart, doublings multiplies), and the FMA form as run."""

    kernel: str
    paper: Counts
    unfused: Counts
    fused: Counts


def fma_rows(kernels: Mapping[str, CostedKernel]) -> list[FmaRow]:
    """The "FMA form" table of the report, one row per kernel, from the kernels the
    paper form prints (the FMA form is derived from each as the C emitter derives it)."""
    return [FmaRow(name, PAPER.count(ck.kernel), UNFUSED.count(ck.kernel),
                   FMA.count(fma_form(ck.kernel))) for name, ck in kernels.items()]  # fmt: skip


def _fma_table(rows: Sequence[FmaRow]) -> list[list[str]]:
    """The table's cells: the classes the FMA form changes, each form's total of them,
    and what neither changes (trig, cmp) once."""
    other = ("trig", "cmp")

    def rest(c: Counts) -> str:
        return ", ".join(f"{getattr(c, k)} {k}" for k in other if getattr(c, k)) or "-"

    out = []
    for r in rows:
        u, f = r.unfused, r.fused
        out.append([f"`{r.kernel}`", r.paper.summary(), *(str(getattr(u, k)) for k in
                    ("mul", "add", "div", "sqrt")), str(u.total - u.trig - u.cmp),
                    *(str(getattr(f, k)) for k in ("fma", "mul", "add", "div", "sqrt")),
                    str(f.total - f.trig - f.cmp), rest(f)])  # fmt: skip
    return out


@dataclass(frozen=True)
class PaperDiff:
    kernels: Mapping[str, CostedKernel]
    figures: Sequence[Figure]
    puma_rows: Sequence[tuple[str, Counts]]
    variants: Sequence[tuple[CostedKernel, CostedKernel]] = ()  # (variant, paper kernel)
    arms: Sequence[ArmIK] = ()  # puma_ik per geometry, beside the paper's table
    fma: Sequence[FmaRow] = ()  # every kernel's counts in the paper form and the FMA form

    def cells(self) -> list[Cell]:
        """Every cell: sequential, parallel and Puma, in the paper's order."""
        reasons = recorded_reasons()
        tables = paper_tables()
        cells: list[Cell] = []

        def add(table: str, section: str, op: str, rep: str, norm: bool, quantity: str,
                paper: int, derived: int, kernel: str) -> None:  # fmt: skip
            verdict = _verdict(paper, derived)
            reason = "" if verdict == "match" else reasons.get((table, op, rep, norm, quantity), "")
            cells.append(Cell(table, section, op, rep, norm, quantity, paper, derived, verdict,
                              reason, kernel))  # fmt: skip

        def add_parallel(f: Figure, quantity: str, pair: tuple[int, int]) -> None:
            paper = (f.paper_procs, f.paper_cycles)
            at = PARALLEL.index(quantity)
            verdict = pair_verdict(paper, pair, at)
            key = (f.table, f.operation, f.representation, f.normalized, quantity)
            reason = "" if verdict == "match" else "; ".join(
                r for r in (reasons.get(key, ""), _how(f, quantity)) if r)  # fmt: skip
            cells.append(Cell(
                f.table, f.section, f.operation, f.representation, f.normalized, quantity,
                paper[at], pair[at], verdict, reason, f.kernel, optimum=f.optimum,
                optimum_procs=f.optimum_procs, fused_cycles=f.fused_cycles, proved=f.proved,
                pair_procs=pair[0], pair_cycles=pair[1],
            ))  # fmt: skip

        for row in tables["summary"]:
            for rep in ("HT", "QV"):
                kernel = SUMMARY_KERNELS[(row["operation"], row["normalized"], rep)]
                counts = self.kernels[kernel].paper.as_dict()
                for q in SEQUENTIAL:
                    add("summary", "4.4", row["operation"], rep, row["normalized"], q,
                        row[rep.lower()][q], counts[q], kernel)  # fmt: skip
        for row in tables["text"]:
            if "procs" not in row:
                rep, kernel = TEXT_KERNELS[row["what"]]
                counts = self.kernels[kernel].paper.as_dict()
                for q in SEQUENTIAL:
                    if q in row:
                        add("text", row["section"], row["what"], rep, False, q, row[q],
                            counts[q], kernel)  # fmt: skip
        for f in self.figures:
            add_parallel(f, "procs", (f.procs, f.procs_cycles))
            add_parallel(f, "cycles", (f.cycles_procs, f.cycles))
        derived = dict(self.puma_rows)
        for row in tables["puma_ik"]:
            counts = derived[row["component"]].as_dict()
            for q in PUMA:
                add("puma_ik", "5", row["component"], "QV", False, q, row[q], counts[q], "puma_ik")
        return cells


def tally(cells: Sequence[Cell]) -> dict[str, int]:
    """The verdicts, a parallel row (its processors and cycles cells) counted once: the
    best of its cells', each the verdict of an achievable pair against the paper's."""
    rows: dict[tuple[str, str, str, str, bool], str] = {}
    counts = dict.fromkeys(VERDICTS, 0)
    for c in cells:
        if c.quantity not in PARALLEL:
            counts[c.verdict] += 1
            continue
        key = (c.table, c.section, c.operation, c.representation, c.normalized)
        seen = rows.get(key, "worse")
        rows[key] = min(seen, c.verdict, key=("better", "match", "worse").index)
    for verdict in rows.values():
        counts[verdict] += 1
    return counts


def _mark(c: Cell) -> str:
    return str(c.derived) if c.verdict == "match" else f"{c.paper} -> {c.derived} ({c.verdict})"


def _grid(cells: Sequence[Cell]) -> list[tuple[str, str, list[str]]]:
    """Sequential rows of the Sec. 4.4 table: (operation, norm, marks for HT then QV)."""
    marks: dict[tuple[str, bool], dict[tuple[str, str], str]] = {}
    for c in cells:
        if c.table == "summary" and c.quantity in SEQUENTIAL:
            marks.setdefault((c.operation, c.normalized), {})[c.representation, c.quantity] = _mark(
                c
            )
    return [
        (op, "yes" if norm else "-", [m[r, q] for r in ("HT", "QV") for q in SEQUENTIAL])
        for (op, norm), m in marks.items()
    ]


def _parallel_grid(figures: Sequence[Figure]) -> list[tuple[str, str, list[str]]]:
    """Parallel rows of the Sec. 4.4 table: (operation, norm, the HT row, the QV row)."""
    rows: dict[tuple[str, bool], dict[str, str]] = {}
    for f in figures:
        if f.table == "summary":
            rows.setdefault((f.operation, f.normalized), {})[f.representation] = row_text(f)
    return [(op, "yes" if norm else "-", [m["HT"], m["QV"]]) for (op, norm), m in rows.items()]


def _arm_tables(arms: Sequence[ArmIK]) -> dict[str, object]:
    """The IK of each geometry: cost rows (component, a cell per geometry) and
    schedule rows (P, cycles per geometry, * where not proved optimal)."""
    costs = [(label, [dict(a.rows)[label].summary() for a in arms]) for label, _ in arms[0].rows]
    cycles = [(p, [f"{s.cycles}{'' if s.proved else '*'}" for a in arms for s in a.schedules
                   if p == s.P]) for p in ARM_PROCESSORS]  # fmt: skip
    return {"arm_names": [a.geometry.name for a in arms], "arm_costs": costs, "arm_cycles": cycles,
            "arm_geometries": [a.geometry.summary() for a in arms]}  # fmt: skip


def render_report(diff: PaperDiff) -> str:
    """``report.md``: the paper's tables beside the derived figures."""
    cells = diff.cells()
    counts = tally(cells)
    return render_template(
        "report",
        "report.md.jinja",
        "<!--",
        " -->",
        sequential=_grid(cells),
        parallel=_parallel_grid(diff.figures),
        text_cells=[c for c in cells if c.table == "text"],
        figures=list(diff.figures),
        doubled=[f for f in diff.figures if f.doublings],
        puma=[c for c in cells if c.table == "puma_ik"],
        differing=[c for c in cells if c.verdict != "match"],
        counts=counts,
        rows=sum(counts.values()),
        parallel_rows=len(diff.figures),
        total=len(cells),
        tolerance=f"{TOLERANCE:g}",
        **(_arm_tables(diff.arms) if diff.arms else {"arm_names": []}),
        variants=[(v.kernel.name, v.paper.summary(), b.kernel.name, b.paper.summary())
                  for v, b in diff.variants],  # fmt: skip
        fma=_fma_table(diff.fma),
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
