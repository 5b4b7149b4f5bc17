"""The paper's parallel figures (Secs. 4.3 and 4.4), derived: processors and
cycles on the paper's machine (one add or multiply per processor per cycle).

    kernels {name: Kernel} --parallel_figures(ops, schedules)--> [Figure(...)]
        Figure: the paper's (procs, cycles) beside achievable (procs, cycles) pairs:
          (cycles_procs, cycles)   the exact optimum at the paper's P, on the fewest
                                   processors that reach it
          (procs, procs_cycles)    the fewest processors that reach the paper's cycles
                                   (the optimum's, if the paper's cannot be reached)
          optimum                  the critical path, and the fewest processors reaching it
          fused                    a normalized operation scheduled as one DAG
          doubled_*                the same, with the paper's accounting of doublings
          (every schedule behind a figure is run on the simulator and must agree
           with the reference to the tolerance; the error itself is not kept)

A normalized operation is two stages run one after the other (Sec. 4.3.4):
cycles add, processors take the larger; the fused figures schedule the whole
normalized kernel at once. The schedules take a doubling as free; the ``doubled``
figures count each doubling as an operation, as the paper's Procedure 2 does (see
:mod:`spatialgen.schedule.doublings`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from spatialgen.errors import VerificationError
from spatialgen.ir import Kernel
from spatialgen.machine import PAPER_MACHINE
from spatialgen.paper import NORMALIZED_STAGES, SUMMARY_KERNELS, TEXT_KERNELS, paper_tables
from spatialgen.references import REFERENCES
from spatialgen.samples import sample_inputs
from spatialgen.schedule import (
    Schedule,
    dag,
    doublings,
    doublings_as_operations,
    min_processors,
    optimal_schedule,
    simulate,
)
from spatialgen.spec import Operation
from spatialgen.verify import TOLERANCE, relative_error

SIMULATED_CASES = 200

Schedules = Mapping[tuple[str, int], Schedule]
"""Schedules already computed, by (kernel name, P): the exact optimum on P processors."""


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
    cycles: int  # the exact optimum at the paper's P
    cycles_procs: int  # the fewest processors reaching ``cycles`` (at most the paper's P)
    procs: int  # the fewest processors reaching ``procs_cycles``
    procs_cycles: int  # the paper's cycles, or the optimum where the paper's are out of reach
    optimum: int  # cycles with unlimited processors
    optimum_procs: int
    proved: bool  # every exact schedule and every fewest-processor search is proved
    fused_cycles: int | None  # normalized rows: the whole kernel at the paper's P
    fused_optimum: int | None
    fused_optimum_procs: int | None
    doublings: int  # slots the doublings take under the paper's accounting (0: none)
    doubled_procs: int | None  # doublings counted: fewest P reaching the paper's cycles
    doubled_cycles_procs: int | None  # doublings counted: fewest P reaching ``cycles``

    @property
    def pairs(self) -> tuple[tuple[int, int], ...]:
        """The achievable (processors, cycles) the row states, fewest cycles first."""
        found = {(self.cycles_procs, self.cycles), (self.procs, self.procs_cycles)}
        return tuple(sorted(found, key=lambda pc: (pc[1], pc[0])))


class _Staged(NamedTuple):
    """The stages scheduled on P processors: cycles added, one schedule per stage."""

    P: int  # noqa: N815 - the paper's name for the number of processors
    cycles: int
    proved: bool
    schedules: tuple[Schedule, ...]


@dataclass
class _Stages:
    """The kernels a figure schedules: one, or two stages run one after the other."""

    kernels: tuple[Kernel, ...]
    known: Schedules
    _at: dict[int, _Staged] = field(default_factory=dict)

    def _optimum(self, kernel: Kernel, processors: int) -> Schedule:
        known = self.known.get((kernel.name, processors))
        # a build may schedule another compilation of the same name; only an equal kernel
        # on the paper's machine is the schedule this search would find
        if known is not None and known.kernel == kernel and known.profile == PAPER_MACHINE:
            return known
        return optimal_schedule(kernel, processors).schedule

    def at(self, processors: int) -> _Staged:
        """Every stage's exact optimum on ``processors``."""
        if processors not in self._at:
            found = tuple(self._optimum(k, processors) for k in self.kernels)
            self._at[processors] = _Staged(processors, sum(s.cycles for s in found),
                                           all(s.proved for s in found), found)  # fmt: skip
        return self._at[processors]

    def optimum(self) -> tuple[int, int, bool]:
        found = [min_processors(k) for k in self.kernels]
        return (sum(m.schedule.cycles for m in found), max(m.P for m in found),
                all(m.proved for m in found))  # fmt: skip

    def fewest(self, cycles: int) -> tuple[_Staged | None, bool]:
        """The least P whose schedule takes at most ``cycles`` (None: no P does), and
        whether every P below it is proved not to.

        Args:
            cycles: the cycles to reach.
        """
        graphs = [dag(k) for k in self.kernels]
        if sum(d.critical_path for d in graphs) > cycles:
            return None, True
        proved = True
        # each stage's ASAP width reaches its critical path, so their largest suffices
        for p in range(max(1, math.ceil(max(d.work for d in graphs) / cycles)),
                       max(d.width for d in graphs) + 1):  # fmt: skip
            staged = self.at(p)
            if staged.cycles <= cycles:
                return staged, proved
            proved = proved and staged.proved
        raise AssertionError("the ASAP width reaches the critical path")  # pragma: no cover


def check_simulation(
    schedule: Schedule, kernel: Kernel, op: Operation, cases: int = SIMULATED_CASES, seed: int = 7
) -> None:
    """Run ``schedule`` on the simulator against the numpy reference.

    Only the verdict is kept: the worst error itself depends on the machine's
    BLAS and libm, and no measured figure may reach a committed file.

    Raises:
        VerificationError: an output is off the reference by more than the tolerance.
    """
    inputs = sample_inputs(op, cases, seed=seed)
    got = simulate(schedule, {k: v.T for k, v in inputs.items()})
    want = REFERENCES[op.name](*[inputs[p.name] for p in op.inputs])
    err = relative_error(np.asarray(got["out"]).T, want)
    if not err <= TOLERANCE:
        raise VerificationError(
            f"{kernel.name} scheduled on {schedule.P} processors: simulated relative error "
            f"{err:.3g} > {TOLERANCE:g} against the reference"
        )


def _figure(
    row: dict[str, object], kernels: Sequence[Kernel], ops: Sequence[Operation],
    fused: tuple[Kernel, Operation] | None, known: Schedules, seed: int,
) -> Figure:  # fmt: skip
    paper_procs, paper_cycles = int(row["procs"]), int(row["cycles"])  # type: ignore[call-overload]
    stages = _Stages(tuple(kernels), known)
    at_paper = stages.at(paper_procs)
    optimum, optimum_procs, proved = stages.optimum()
    cycles_found, cycles_proved = stages.fewest(at_paper.cycles)
    procs_cycles = max(paper_cycles, optimum)
    procs_found, procs_proved = stages.fewest(procs_cycles)
    assert cycles_found is not None and procs_found is not None  # both at least the optimum
    proved = proved and at_paper.proved and cycles_proved and procs_proved
    simulated = [
        (s, k, op)
        for staged in (at_paper, cycles_found, procs_found)
        for s, k, op in zip(staged.schedules, kernels, ops, strict=True)
    ]
    fused_figures: tuple[int | None, int | None, int | None] = (None, None, None)
    if fused is not None:
        at_p = optimal_schedule(fused[0], paper_procs)
        best = min_processors(fused[0])
        fused_figures = (at_p.schedule.cycles, best.schedule.cycles, best.P)
        proved = proved and at_p.proved and best.proved
        simulated.append((at_p.schedule, *fused))
    slots = sum(doublings(k) for k in kernels)
    doubled_procs: int | None = procs_found.P  # no doublings: the figures above
    doubled_cycles_procs: int | None = cycles_found.P
    if slots:
        doubled = _Stages(tuple(doublings_as_operations(k) for k in kernels), {})
        (for_paper, ok_paper), (for_cycles, ok_cycles) = (
            doubled.fewest(paper_cycles), doubled.fewest(at_paper.cycles))  # fmt: skip
        proved = proved and ok_paper and ok_cycles
        doubled_procs = for_paper.P if for_paper is not None else None
        doubled_cycles_procs = for_cycles.P if for_cycles is not None else None
        simulated += [
            (s, k, op)
            for staged in (for_paper, for_cycles)
            if staged is not None
            for s, k, op in zip(staged.schedules, doubled.kernels, ops, strict=True)
        ]
    # a schedule behind several figures is run once
    for schedule, kernel, op in {id(s): (s, k, op) for s, k, op in simulated}.values():
        check_simulation(schedule, kernel, op, seed=seed)
    return Figure(
        table=str(row["table"]), section=str(row["section"]), operation=str(row["operation"]),
        representation=str(row["representation"]), normalized=bool(row["normalized"]),
        kernel=(fused[0] if fused else kernels[0]).name, paper_procs=paper_procs,
        paper_cycles=paper_cycles, cycles=at_paper.cycles, cycles_procs=cycles_found.P,
        procs=procs_found.P, procs_cycles=procs_cycles, optimum=optimum,
        optimum_procs=optimum_procs, proved=proved, fused_cycles=fused_figures[0],
        fused_optimum=fused_figures[1], fused_optimum_procs=fused_figures[2],
        doublings=slots, doubled_procs=doubled_procs, doubled_cycles_procs=doubled_cycles_procs,
    )  # fmt: skip


def parallel_figures(
    kernels: Mapping[str, Kernel],
    ops: Mapping[str, Operation],
    schedules: Schedules | None = None,
    seed: int = 7,
) -> list[Figure]:
    """Every parallel cell of the paper: the Sec. 4.4 table and the text figures.

    Args:
        kernels: the compiled catalogue kernels by name.
        ops: the catalogue operations by name (for sampling inputs).
        seed: the seed of the random inputs each schedule is simulated on.
        schedules: schedules the caller has already computed, by (kernel name, P), each
            the exact optimum (:func:`~spatialgen.schedule.optimal_schedule`) on the
            paper's machine; one of an equal kernel is used instead of scheduling again.
    """
    known: Schedules = schedules or {}
    tables = paper_tables()
    figures = []
    for row in tables["summary"]:
        for rep in ("HT", "QV"):
            name = SUMMARY_KERNELS[(row["operation"], row["normalized"], rep)]
            cells = {"table": "summary", "section": "4.4", "operation": row["operation"],
                     "representation": rep, "normalized": row["normalized"],
                     **row[rep.lower()]}  # fmt: skip
            if row["normalized"]:
                stages = NORMALIZED_STAGES[name]
                figures.append(_figure(cells, [kernels[s] for s in stages],
                                       [ops[s] for s in stages], (kernels[name], ops[name]),
                                       known, seed))  # fmt: skip
            else:
                figures.append(_figure(cells, [kernels[name]], [ops[name]], None, known, seed))
    for row in tables["text"]:
        if "procs" in row:
            rep, name = TEXT_KERNELS[row["what"]]
            cells = {"table": "text", "section": row["section"], "operation": row["what"],
                     "representation": rep, "normalized": False, "procs": row["procs"],
                     "cycles": row["cycles"]}  # fmt: skip
            figures.append(_figure(cells, [kernels[name]], [ops[name]], None, known, seed))
    return figures
