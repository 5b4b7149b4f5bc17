"""The exact optimum by branch and bound, within a budget of search steps.

    Kernel --optimal_schedule(P, profile, budget)--> Optimum(schedule, lower_bound, steps)
    Kernel --min_processors(profile, budget)------> MinProcessors(P, schedule, proved, steps)

The budget counts search steps (states visited), not seconds, so that the result
is a function of the kernel, the profile and the budget alone, never of the
machine that runs the search. When it runs out, the best schedule found so far
(at worst the list schedule) is returned, not proved. Memory is bounded and linear
in the kernel's size whatever the latencies: the search skips cycles that issue nothing,
its window test works on the distinct earliest and due cycles only, and its memo
of failed states keeps at most :data:`MEMO_ENTRIES`.
"""

from __future__ import annotations

import bisect
import math
from array import array
from collections import OrderedDict
from collections.abc import Iterator
from dataclasses import dataclass

from spatialgen.ir import Kernel
from spatialgen.machine import PAPER_MACHINE, LatencyProfile
from spatialgen.schedule.graph import Dag, dag
from spatialgen.schedule.list_scheduling import check_processors, list_issue
from spatialgen.schedule.model import Schedule, assemble

DEFAULT_BUDGET = 100_000
"""Search steps per call: about 2 to 10 seconds of search for a kernel of 100
instructions. On the paper's machine every catalogue and Puma kernel, on every P
up to its ASAP width, is settled in at most 3880 steps (but one, unsettled by any
budget tried, ``ht_compose_normalized_scaled`` on 5); under :data:`MODERN
<spatialgen.machine.MODERN>` the hardest proved takes 52344."""

MEMO_ENTRIES = 1 << 15
"""Failed states remembered per search; the least recently used go first."""


@dataclass(frozen=True)
class Optimum:
    """The best schedule found, the best lower bound known (equal to
    ``schedule.cycles`` when the schedule is proved optimal), and the search
    steps spent."""

    schedule: Schedule
    lower_bound: int
    steps: int

    @property
    def proved(self) -> bool:
        """Whether no schedule on ``schedule.P`` processors is shorter."""
        return self.schedule.proved


@dataclass(frozen=True)
class MinProcessors:
    """The fewest processors found that run the kernel in its critical path, a
    schedule doing so, whether fewer processors are proved not to suffice, and
    the search steps spent."""

    P: int  # noqa: N815 - the paper's name for the number of processors
    schedule: Schedule
    proved: bool
    steps: int


_Key = tuple[int, bytes]  # the issued nodes as bits; the nodes in flight and cycles to go


class _Exhausted(Exception):
    """The search spent its budget."""


class _Budget:
    """Search steps left, shared by every search of one call."""

    def __init__(self, steps: int) -> None:
        if isinstance(steps, bool) or not isinstance(steps, int) or steps < 0:
            raise ValueError(
                f"the search budget must be a whole number of steps >= 0, not {steps!r}"
            )
        self.total = self.left = steps

    def spend(self) -> None:
        if self.left == 0:
            raise _Exhausted
        self.left -= 1

    @property
    def spent(self) -> int:
        return self.total - self.left


class _Frame:
    """One state on the search path: the cycle it issues in, its memo key and the
    cycle it was entered in (earlier when the cycles between issue nothing), the
    choices left, and the choice in force."""

    __slots__ = ("choices", "chosen", "cycle", "entered", "key")

    def __init__(
        self, cycle: int, key: _Key, entered: int, choices: Iterator[tuple[int, ...]]
    ) -> None:
        self.cycle, self.key, self.entered, self.choices = cycle, key, entered, choices
        self.chosen: tuple[int, ...] = ()


class _Search:
    """Is there a schedule of at most ``horizon`` cycles? Depth first, one issuing
    cycle at a time, on an explicit stack. Every cycle issues min(P, ready)
    instructions, which loses no schedule (an idle processor can always take a
    ready instruction earlier); the instructions due in this cycle (deadline =
    horizon - tail + 1) go first, interchangeable instructions (same successors
    and latency) are tried in one order only, and a state is cut when an
    instruction cannot meet its deadline, when the instructions confined to a
    window of cycles outnumber its slots, or when the same state already failed
    no later."""

    def __init__(self, d: Dag, processors: int, horizon: int, budget: _Budget) -> None:
        self.d = d
        self.P = processors
        self.budget = budget
        self.due = [horizon - q + 1 for q in d.tail]
        self.kind = [(d.succs[i], d.latency[i]) for i in range(d.work)]
        self.failed: OrderedDict[_Key, int] = OrderedDict()
        self.issue = [0] * d.work  # issue cycle, 0 while not issued
        self.ready_at = [0] * d.work
        self.mask = 0  # the issued nodes as bits
        self.count = 0

    def run(self) -> dict[int, int] | None:
        """Issue cycles of a schedule within the horizon, or None if there is none.

        Raises:
            _Exhausted: the budget ran out first.
        """
        stack: list[_Frame] = []
        cycle = 1
        while True:
            if self.count == self.d.work:
                return dict(enumerate(self.issue))
            frame = self._open(cycle)
            if frame is not None:
                stack.append(frame)
            while stack:  # the next choice of the deepest state that has one left
                top = stack[-1]
                self._set(top.chosen, 0)
                chosen = next(top.choices, None)
                if chosen is not None:
                    top.chosen = chosen
                    self._set(chosen, top.cycle)
                    cycle = top.cycle + 1
                    break
                stack.pop()
                self._remember(top.key, top.entered)
            else:
                return None

    def _set(self, nodes: tuple[int, ...], cycle: int) -> None:
        """Issue ``nodes`` in ``cycle``, or take them back (cycle 0)."""
        for i in nodes:
            self.issue[i] = cycle
            self.ready_at[i] = cycle + self.d.latency[i] if cycle else 0
            self.mask ^= 1 << i
        self.count += len(nodes) if cycle else -len(nodes)

    def _open(self, cycle: int) -> _Frame | None:
        """The state reached in ``cycle`` with its choices, or None when it is cut.
        A cycle in which nothing can issue is skipped."""
        self.budget.spend()
        flight = [x for i, r in enumerate(self.ready_at) if r > cycle for x in (i, r - cycle)]
        key = (self.mask, array("I", flight).tobytes())  # packed: the memo's bulk
        if self.failed.get(key, cycle + 1) <= cycle:
            self.failed.move_to_end(key)
            return None
        est = self._earliest(cycle)
        if est is None or not self._fits(est):
            self._remember(key, cycle)
            return None
        issue = self.issue
        start = min(e for i, e in enumerate(est) if not issue[i])
        ready = [i for i, e in enumerate(est) if e == start and not issue[i]]
        ready.sort(key=lambda i: (self.due[i], -self.d.tail[i], i))
        return _Frame(start, key, cycle, self._choices(ready, start))

    def _remember(self, key: _Key, cycle: int) -> None:
        self.failed[key] = cycle
        self.failed.move_to_end(key)
        if len(self.failed) > MEMO_ENTRIES:
            self.failed.popitem(last=False)

    def _earliest(self, cycle: int) -> list[int] | None:
        """Earliest issue cycle of every node not yet issued (0 for issued ones), or
        None when one misses its deadline."""
        issue, ready_at, due, latency = self.issue, self.ready_at, self.due, self.d.latency
        est = [0] * self.d.work
        for i, preds in enumerate(self.d.preds):
            if issue[i]:
                continue
            e = cycle
            for p in preds:
                r = ready_at[p] if issue[p] else est[p] + latency[p]
                if r > e:
                    e = r
            if e > due[i]:
                return None
            est[i] = e
        return est

    def _fits(self, est: list[int]) -> bool:
        """The window test: for every a <= b, the nodes that must issue within cycles
        a..b fit its P * (b - a + 1) slots. Only the distinct earliest cycles (for a)
        and due cycles (for b) need trying, so the work does not grow with latency."""
        due, processors = self.due, self.P
        left = [i for i, c in enumerate(self.issue) if not c]
        dues = sorted({due[i] for i in left})
        column = {b: j for j, b in enumerate(dues)}
        starting: dict[int, list[int]] = {}
        for i in left:
            starting.setdefault(est[i], []).append(column[due[i]])
        confined = [0] * len(dues)  # by due cycle: the nodes with est >= a
        for a in sorted(starting, reverse=True):
            for j in starting[a]:
                confined[j] += 1
            inside = 0
            # est <= due, so no node counted yet is due before a
            for j in range(bisect.bisect_left(dues, a), len(dues)):
                inside += confined[j]
                if inside > processors * (dues[j] - a + 1):
                    return False
        return True

    def _choices(self, ready: list[int], cycle: int) -> Iterator[tuple[int, ...]]:
        """The sets of min(P, ready) nodes to issue, the due ones in every set."""
        if len(ready) <= self.P:
            yield tuple(ready)
            return
        due = tuple(i for i in ready if self.due[i] == cycle)
        if len(due) > self.P:
            return
        classes: dict[tuple[tuple[int, ...], int], list[int]] = {}
        for i in ready:
            if self.due[i] != cycle:
                classes.setdefault(self.kind[i], []).append(i)
        groups = list(classes.values())

        def pick(g: int, room: int) -> Iterator[tuple[int, ...]]:
            if room == 0:
                yield ()
                return
            if g == len(groups):
                return
            rest = sum(len(x) for x in groups[g + 1 :])
            for k in range(min(room, len(groups[g])), max(0, room - rest) - 1, -1):
                for tail in pick(g + 1, room - k):
                    yield tuple(groups[g][:k]) + tail

        yield from (due + c for c in pick(0, self.P - len(due)))


def optimal_schedule(
    kernel: Kernel,
    processors: int,
    profile: LatencyProfile = PAPER_MACHINE,
    budget: int = DEFAULT_BUDGET,
) -> Optimum:
    """The shortest schedule on P processors, by branch and bound.

    The list schedule is the first incumbent; then each horizon from the lower
    bound up is searched until one is feasible. The schedule is proved optimal
    when it meets the lower bound or every shorter horizon was searched to the
    end; when ``budget`` steps run out first, the best schedule found is
    returned, not proved.

    Args:
        kernel: the kernel.
        processors: P >= 1.
        profile: the latencies.
        budget: search steps (states visited) for all horizons together.
    """
    check_processors(processors)
    steps = _Budget(budget)
    d = dag(kernel, profile)
    best = list_issue(d, processors)
    bound = d.lower_bound(processors)
    try:
        while bound < d.cycles(best):
            found = _Search(d, processors, bound, steps).run()
            if found is not None:
                best = found
            else:
                bound += 1
    except _Exhausted:
        pass
    proved = d.cycles(best) <= bound
    return Optimum(assemble(d, processors, best, proved), bound, steps.spent)


def min_processors(
    kernel: Kernel, profile: LatencyProfile = PAPER_MACHINE, budget: int = DEFAULT_BUDGET
) -> MinProcessors:
    """The smallest P whose optimal schedule is as short as the critical path.

    P runs up from ceil(work / critical path); each P is settled by the list
    schedule or by the branch and bound of :func:`optimal_schedule`. The ASAP
    width always suffices. When the budget runs out, a P that needs the search is
    skipped and the result is not proved.

    Args:
        kernel: the kernel.
        profile: the latencies.
        budget: search steps for all processor counts together.
    """
    steps = _Budget(budget)
    d = dag(kernel, profile)
    cp = d.critical_path
    proved = True
    low = max(1, math.ceil(d.work / cp)) if cp else 1
    for p in range(low, max(d.width, low) + 1):
        issue = list_issue(d, p)
        if d.cycles(issue) > cp:
            try:
                found = _Search(d, p, cp, steps).run()
            except _Exhausted:
                proved = False
                continue
            if found is None:
                continue
            issue = found
        return MinProcessors(p, assemble(d, p, issue, True), proved, steps.spent)
    raise AssertionError("the ASAP width always reaches the critical path")  # pragma: no cover
