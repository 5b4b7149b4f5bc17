"""The paper's parallel figures (Secs. 4.3 and 4.4), derived: processors and
cycles on the paper's machine (one add or multiply per processor per cycle).

    kernels {name: Kernel} --parallel_figures()--> [Figure(...)]
        Figure: the paper's (procs, cycles) beside
          cycles      the exact optimum at the paper's P (staged for normalized rows)
          procs       the fewest processors that reach the paper's cycles
          optimum     the critical path, and the fewest processors reaching it
          fused       a normalized operation scheduled as one DAG
          (every schedule behind a figure is run on the simulator and must agree
           with the reference to the tolerance; the error itself is not kept)

A normalized operation is two stages run one after the other (Sec. 4.3.4):
cycles add, processors take the larger; the fused figures schedule the whole
normalized kernel at once. Every schedule a figure rests on is executed by the
register-machine simulator against the independent numpy reference.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from spatialgen.errors import VerificationError
from spatialgen.ir import Kernel
from spatialgen.paper import SUMMARY_KERNELS, TEXT_KERNELS, paper_tables
from spatialgen.references import REFERENCES
from spatialgen.samples import sample_inputs
from spatialgen.schedule import (
    NORMALIZED_STAGES,
    Schedule,
    dag,
    min_processors,
    optimal_schedule,
)
from spatialgen.simulate import simulate
from spatialgen.spec import Operation
from spatialgen.verify import TOLERANCE, relative_error

SIMULATED_CASES = 200


@dataclass(frozen=True)
class Figure:
    """One row of the paper's parallel columns, and what the compiler derives."""

    table: str  # "summary" or "text"
    section: str
    operation: str  # the paper's row
    representation: str
    normalized: bool
    kernel: str
    paper_procs: int
    paper_cycles: int
    cycles: int  # at the paper's P
    procs: int  # fewest processors reaching the paper's cycles (or the optimum if slower)
    optimum: int  # cycles with unlimited processors
    optimum_procs: int
    proved: bool  # every exact schedule behind the figure is proved optimal
    fused_cycles: int | None  # normalized rows: the whole kernel at the paper's P
    fused_optimum: int | None
    fused_optimum_procs: int | None


@dataclass(frozen=True)
class _Stages:
    """The kernels a figure schedules: one, or two stages run one after the other."""

    kernels: tuple[Kernel, ...]

    def cycles(self, processors: int) -> tuple[int, bool, list[Schedule]]:
        results = [optimal_schedule(k, processors) for k in self.kernels]
        cycles = sum(r.schedule.cycles for r in results)
        return cycles, all(r.proved for r in results), [r.schedule for r in results]

    def optimum(self) -> tuple[int, int, bool]:
        found = [min_processors(k) for k in self.kernels]
        return (sum(m.schedule.cycles for m in found), max(m.P for m in found),
                all(m.proved for m in found))  # fmt: skip

    def fewest_processors(self, cycles: int, upper: int) -> int | None:
        """The least P whose schedule takes at most ``cycles`` (None: none does)."""
        work = max(dag(k).work for k in self.kernels)
        for p in range(max(1, math.ceil(work / cycles)), upper + 1):
            if self.cycles(p)[0] <= cycles:
                return p
        return None


def check_simulation(
    schedule: Schedule, kernel: Kernel, op: Operation, cases: int = SIMULATED_CASES
) -> None:
    """Run ``schedule`` on the simulator against the numpy reference.

    Only the verdict is kept: the worst error itself depends on the machine's
    BLAS and libm, and no measured figure may reach a committed file.

    Raises:
        VerificationError: an output is off the reference by more than the tolerance.
    """
    inputs = sample_inputs(op, cases, seed=7)
    got = simulate(schedule, kernel, {k: v.T for k, v in inputs.items()})
    want = REFERENCES[op.name](*[inputs[p.name] for p in op.inputs])
    err = relative_error(np.asarray(got["out"]).T, want)
    if not err <= TOLERANCE:
        raise VerificationError(
            f"{kernel.name} scheduled on {schedule.P} processors: simulated relative error "
            f"{err:.3g} > {TOLERANCE:g} against the reference"
        )


def _figure(
    row: dict[str, object], stages: _Stages, ops: Sequence[Operation],
    fused: Kernel | None, fused_op: Operation | None,
) -> Figure:  # fmt: skip
    paper_procs, paper_cycles = int(row["procs"]), int(row["cycles"])  # type: ignore[call-overload]
    cycles, proved, schedules = stages.cycles(paper_procs)
    optimum, optimum_procs, opt_proved = stages.optimum()
    widest = max(dag(k).width for k in stages.kernels)
    procs = stages.fewest_processors(max(paper_cycles, optimum), max(widest, paper_procs))
    assert procs is not None  # the widest level always reaches the optimum
    simulated = [(s, k, op) for s, k, op in zip(schedules, stages.kernels, ops, strict=True)]
    fused_figures: tuple[int | None, int | None, int | None] = (None, None, None)
    if fused is not None and fused_op is not None:
        at_p = optimal_schedule(fused, paper_procs)
        best = min_processors(fused)
        fused_figures = (at_p.schedule.cycles, best.schedule.cycles, best.P)
        proved = proved and at_p.proved and best.proved
        simulated.append((at_p.schedule, fused, fused_op))
    for schedule, kernel, op in simulated:
        check_simulation(schedule, kernel, op)
    return Figure(
        table=str(row["table"]), section=str(row["section"]), operation=str(row["operation"]),
        representation=str(row["representation"]), normalized=bool(row["normalized"]),
        kernel=(fused or stages.kernels[0]).name, paper_procs=paper_procs,
        paper_cycles=paper_cycles, cycles=cycles, procs=procs, optimum=optimum,
        optimum_procs=optimum_procs, proved=proved and opt_proved,
        fused_cycles=fused_figures[0], fused_optimum=fused_figures[1],
        fused_optimum_procs=fused_figures[2],
    )  # fmt: skip


def parallel_figures(kernels: Mapping[str, Kernel], ops: Mapping[str, Operation]) -> list[Figure]:
    """Every parallel cell of the paper: the Sec. 4.4 table and the text figures.

    Args:
        kernels: the compiled catalogue kernels by name.
        ops: the catalogue operations by name (for sampling inputs).
    """
    tables = paper_tables()
    figures = []
    for row in tables["summary"]:
        for rep in ("HT", "QV"):
            name = SUMMARY_KERNELS[(row["operation"], row["normalized"], rep)]
            cells = {"table": "summary", "section": "4.4", "operation": row["operation"],
                     "representation": rep, "normalized": row["normalized"],
                     **row[rep.lower()]}  # fmt: skip
            if row["normalized"]:
                first, second = NORMALIZED_STAGES[name]
                stages = _Stages((kernels[first], kernels[second]))
                figures.append(_figure(cells, stages, [ops[first], ops[second]],
                                       kernels[name], ops[name]))  # fmt: skip
            else:
                figures.append(_figure(cells, _Stages((kernels[name],)), [ops[name]], None, None))
    for row in tables["text"]:
        if "procs" in row:
            rep, name = TEXT_KERNELS[row["what"]]
            cells = {"table": "text", "section": row["section"], "operation": row["what"],
                     "representation": rep, "normalized": False, "procs": row["procs"],
                     "cycles": row["cycles"]}  # fmt: skip
            figures.append(_figure(cells, _Stages((kernels[name],)), [ops[name]], None, None))
    return figures
