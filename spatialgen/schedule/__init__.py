"""Parallel schedules of a kernel on P processors, after Sec. 4.3 of Funda & Paul.

    Kernel --dag()--> Dag(instrs, preds, succs, latency, release, tail)      graph
                       |-- critical_path, width, work, lower_bound(P)
    Kernel --list_schedule(P)-------> Schedule                              list_scheduling
    Kernel --optimal_schedule(P)----> Optimum(schedule, lower_bound, steps) exact
    Kernel --min_processors()-------> MinProcessors(P, schedule, proved)    exact
    Schedule(kernel, profile, P, cycles, slots: (Slot(instr, cycle, processor)...), proved)
      |-- listing(), to_json()                                              model, text
      |-- validate(schedule) --> ok | ScheduleError                         validation
      '-- simulate(schedule, inputs) --> outputs                            simulator

The machine (:mod:`spatialgen.machine`): P identical, pipelined processors. In
every cycle each processor issues at most one instruction; an instruction of
latency L issued in cycle c has its result ready for instructions issued in
cycle c + L or later, and the processor is free again in cycle c + 1. Cycles and
processors are numbered from 1, as the paper numbers the steps of its
Procedures; inputs are ready in cycle 1 and a schedule lasts until its last
result is ready (the last cycle c + L - 1).

A ``SCALE`` (multiplication by a power of two, negation included) is free, as in
the paper: it takes no processor and no cycle, and is an alias of its operand
that a consumer reads as if folded into it (``t5 = t1 + 2.0*t3``).
"""

from spatialgen.machine import MODERN, PAPER_MACHINE, PROFILES, LatencyProfile, load_profile
from spatialgen.schedule.doublings import doublings, doublings_as_operations
from spatialgen.schedule.exact import (
    DEFAULT_BUDGET,
    MinProcessors,
    Optimum,
    min_processors,
    optimal_schedule,
)
from spatialgen.schedule.graph import Dag, dag, free_aliases
from spatialgen.schedule.list_scheduling import list_schedule
from spatialgen.schedule.model import Schedule, ScheduleError, Slot
from spatialgen.schedule.simulator import simulate
from spatialgen.schedule.text import instr_text, operand_text
from spatialgen.schedule.validation import validate

__all__ = [
    "DEFAULT_BUDGET",
    "MODERN",
    "PAPER_MACHINE",
    "PROFILES",
    "Dag",
    "LatencyProfile",
    "MinProcessors",
    "Optimum",
    "Schedule",
    "ScheduleError",
    "Slot",
    "dag",
    "doublings",
    "doublings_as_operations",
    "free_aliases",
    "instr_text",
    "list_schedule",
    "load_profile",
    "min_processors",
    "operand_text",
    "optimal_schedule",
    "simulate",
    "validate",
]
