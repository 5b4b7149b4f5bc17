"""What a schedule is: which processor issues each costed instruction, and when.

Schedule(kernel, profile, P, cycles, slots: (Slot(instr, cycle, processor)...), proved)
  |-- kernel_name, free (the SCALE instructions, which take no slot)
  |-- listing()   the paper's Procedure style         (spatialgen.schedule.text)
  '-- to_json()   data enough to run it on its own    (spatialgen.schedule.text)
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping
from dataclasses import dataclass

from spatialgen.ir import Instr, Kernel, Op
from spatialgen.machine import LatencyProfile
from spatialgen.schedule.graph import Dag
from spatialgen.schedule.text import listing, schedule_json


class ScheduleError(ValueError):
    """A schedule that reads a value before it is ready, or overbooks a processor."""


@dataclass(frozen=True)
class Slot:
    """One instruction issued in ``cycle`` on ``processor`` (both from 1)."""

    instr: Instr
    cycle: int
    processor: int


@dataclass(frozen=True)
class Schedule:
    """Which processor issues each non-free instruction of ``kernel``, and when;
    ``proved`` says that no schedule on ``P`` processors is shorter."""

    kernel: Kernel
    profile: LatencyProfile
    P: int  # noqa: N815 - the paper's name for the number of processors
    cycles: int
    slots: tuple[Slot, ...]
    proved: bool = False

    @property
    def kernel_name(self) -> str:
        """The name of the kernel scheduled."""
        return self.kernel.name

    @property
    def free(self) -> tuple[Instr, ...]:
        """The kernel's ``SCALE`` instructions, which take no slot."""
        return tuple(ins for ins in self.kernel.body if ins.op is Op.SCALE)

    def to_json(self) -> str:
        """The schedule as JSON, enough to run it without the kernel (see
        :func:`spatialgen.schedule.text.schedule_json`)."""
        return schedule_json(self)

    def listing(self) -> str:
        """The schedule in the style of the paper's Procedures (see
        :func:`spatialgen.schedule.text.listing`)."""
        return listing(self)


def assemble(d: Dag, processors: int, issue: Mapping[int, int], proved: bool) -> Schedule:
    """A :class:`Schedule` from issue cycles by node; within a cycle the processors
    go to the nodes in program order.

    Args:
        d: the graph scheduled.
        processors: P.
        issue: the issue cycle of every node of ``d``.
        proved: whether the schedule is proved optimal.
    """
    slots = []
    for c, group in itertools.groupby(sorted(issue, key=lambda i: (issue[i], i)), issue.get):
        for p, i in enumerate(group, start=1):
            slots.append(Slot(d.instrs[i], c, p))  # type: ignore[arg-type]
    return Schedule(d.kernel, d.profile, processors, d.cycles(issue), tuple(slots), proved)
