"""Critical-path list scheduling: the fast schedule, and the exact search's first incumbent.

Kernel --list_schedule(P, profile)--> Schedule   (proved when it meets the lower bound)
"""

from __future__ import annotations

import heapq

from spatialgen.ir import Kernel
from spatialgen.machine import PAPER_MACHINE, LatencyProfile
from spatialgen.schedule.graph import Dag, dag
from spatialgen.schedule.model import Schedule, assemble


def check_processors(processors: int) -> None:
    """Refuse a processor count that is not a whole number >= 1.

    Args:
        processors: P.
    """
    if isinstance(processors, bool) or not isinstance(processors, int) or processors < 1:
        raise ValueError(f"the number of processors must be an integer >= 1, not {processors!r}")


def list_issue(d: Dag, processors: int) -> dict[int, int]:
    """The issue cycle of every node: in every cycle the ready nodes with the longest
    path to the end go first (ties: program order).

    Args:
        d: the graph.
        processors: P >= 1.
    """
    waiting = [len(ps) for ps in d.preds]
    ready_at = [1] * d.work
    heap = [(-d.tail[i], i) for i in range(d.work) if not d.preds[i]]
    heapq.heapify(heap)
    pending: list[tuple[int, int]] = []  # (ready cycle, node): all predecessors issued
    issue: dict[int, int] = {}
    cycle = 1
    while len(issue) < d.work:
        if not heap:  # nothing ready: go straight to the next cycle where something is
            cycle = max(cycle, pending[0][0])
        while pending and pending[0][0] <= cycle:
            _, i = heapq.heappop(pending)
            heapq.heappush(heap, (-d.tail[i], i))
        for _ in range(min(processors, len(heap))):
            _, i = heapq.heappop(heap)
            issue[i] = cycle
            for s in d.succs[i]:
                ready_at[s] = max(ready_at[s], cycle + d.latency[i])
                waiting[s] -= 1
                if waiting[s] == 0:
                    heapq.heappush(pending, (ready_at[s], s))
        cycle += 1
    return issue


def list_schedule(
    kernel: Kernel, processors: int, profile: LatencyProfile = PAPER_MACHINE
) -> Schedule:
    """Critical-path list scheduling: in every cycle issue the ready instructions
    with the longest path to the end (ties: program order) on the P processors.
    The schedule is flagged proved when it meets :meth:`Dag.lower_bound`.

    Args:
        kernel: the kernel.
        processors: P >= 1.
        profile: the latencies.
    """
    check_processors(processors)
    d = dag(kernel, profile)
    issue = list_issue(d, processors)
    return assemble(d, processors, issue, d.cycles(issue) <= d.lower_bound(processors))
