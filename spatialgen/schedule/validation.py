"""The check that a schedule runs its kernel on its machine.

validate(schedule)  -->  ok | ScheduleError
"""

from __future__ import annotations

from spatialgen.ir import Kernel
from spatialgen.schedule.graph import dag, free_aliases
from spatialgen.schedule.model import Schedule, ScheduleError
from spatialgen.schedule.text import instr_text


def validate(schedule: Schedule, kernel: Kernel | None = None) -> None:
    """Check that ``schedule`` runs ``schedule.kernel`` under ``schedule.profile``.

    Args:
        schedule: the schedule.
        kernel: the kernel the caller means to run, when it has one at hand: a
            schedule of another kernel is refused.

    Raises:
        ScheduleError: the schedule is of another kernel than ``kernel``; an
            instruction is missing, foreign or issued twice, reads a value before
            it is ready; a processor outside 1..P or issuing twice in one cycle is
            used; or ``cycles`` is not when the last result is ready.
    """
    if kernel is not None and kernel != schedule.kernel:
        raise ScheduleError(f"a schedule of {schedule.kernel_name} given for {kernel.name}")
    d = dag(schedule.kernel, schedule.profile)
    alias = free_aliases(schedule.kernel)
    node = {ins: i for i, ins in enumerate(d.instrs)}
    issue: dict[int, int] = {}
    busy: set[tuple[int, int]] = set()
    for s in schedule.slots:
        if s.instr not in node:
            raise ScheduleError(
                f"t{s.instr.dest.id} is not a costed instruction of {schedule.kernel_name}"
            )
        i = node[s.instr]
        if i in issue:
            raise ScheduleError(f"t{s.instr.dest.id} is issued twice")
        if not 1 <= s.processor <= schedule.P or s.cycle < 1:
            raise ScheduleError(
                f"t{s.instr.dest.id}: processor {s.processor} in cycle {s.cycle} is outside "
                f"processors 1..{schedule.P}, cycles 1.."
            )
        if (s.cycle, s.processor) in busy:
            raise ScheduleError(f"processor {s.processor} issues twice in cycle {s.cycle}")
        busy.add((s.cycle, s.processor))
        issue[i] = s.cycle
    if len(issue) != d.work:
        missing = [f"t{ins.dest.id}" for i, ins in enumerate(d.instrs) if i not in issue]
        raise ScheduleError(f"not scheduled: {', '.join(missing)}")
    for i, ps in enumerate(d.preds):
        for p in ps:
            if issue[p] + d.latency[p] > issue[i]:
                raise ScheduleError(
                    f"{instr_text(d.instrs[i], alias)} in cycle {issue[i]} reads "
                    f"t{d.instrs[p].dest.id}, ready only in cycle {issue[p] + d.latency[p]}"
                )
    if schedule.cycles != d.cycles(issue):
        raise ScheduleError(
            f"the last result is ready in cycle {d.cycles(issue)}, not {schedule.cycles}"
        )
