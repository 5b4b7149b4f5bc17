"""Parallel schedules of a kernel on P processors, after Sec. 4.3 of Funda & Paul.

    Kernel --dag()--> Dag(instrs, preds, succs, latency, release, tail)
                       |-- critical_path, width, work
                       |-- list_schedule(P)      --> Schedule
                       |-- optimal_schedule(P)   --> Optimum(schedule, proved, lower_bound)
                       '-- min_processors()      --> MinProcessors(P, schedule, proved)
    Schedule(kernel_name, profile, P, cycles, slots: (Slot(instr, cycle, processor)...),
             free: (SCALE Instr...))  --validate(kernel)-->  ok | ScheduleError
    staged(first, second) --> Staged(first, second: Stage, procs, cycles)   (Sec. 4.3.4)
    fuse(first, second)   --> Kernel  (both stages as one DAG)

The machine: P identical, pipelined processors. In every cycle each processor
issues at most one instruction; an instruction of latency L issued in cycle c
has its result ready for instructions issued in cycle c + L or later, and the
processor is free again in cycle c + 1. Cycles and processors are numbered from
1, as the paper numbers the steps of its Procedures; inputs are ready in cycle 1
and a schedule lasts until its last result is ready (the last cycle c + L - 1).

A ``SCALE`` (multiplication by a power of two, negation included) is free, as in
the paper: it takes no processor and no cycle, and is an alias of its operand
that a consumer reads as if folded into it (``t5 = t1 + 2*t3``).

The paper's machine (:data:`PAPER_MACHINE`) gives every operation one cycle; a
:class:`LatencyProfile` gives each class of operation its own latency.
"""

from __future__ import annotations

import heapq
import itertools
import json
import math
import time
import tomllib
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path

from spatialgen.ir import Input, Instr, Kernel, Op, Operand, Temp, verify

CLASSES = ("add", "mul", "div", "sqrt", "trig", "cmp")
OP_CLASS: dict[Op, str] = {
    Op.ADD: "add", Op.SUB: "add", Op.MUL: "mul", Op.DIV: "div", Op.SQRT: "sqrt",
    Op.SIN: "trig", Op.COS: "trig", Op.ATAN2: "trig", Op.GT: "cmp", Op.GE: "cmp",
    Op.AND: "cmp", Op.SELECT: "cmp", Op.MAX: "cmp", Op.MIN: "cmp", Op.ABS: "cmp",
    Op.COPYSIGN: "cmp",
}  # fmt: skip


class ScheduleError(ValueError):
    """A schedule that reads a value before it is ready, or overbooks a processor."""


@dataclass(frozen=True)
class LatencyProfile:
    """Cycles from issue to result for each class of operation (see :data:`CLASSES`)."""

    name: str
    latency: Mapping[str, int]

    def of(self, op: Op) -> int:
        """The latency of one (non-free) operation.

        Args:
            op: any operation but ``SCALE``.
        """
        return self.latency[OP_CLASS[op]]


PAPER_MACHINE = LatencyProfile("paper", dict.fromkeys(CLASSES, 1))
"""Sec. 4.3: one cycle per add or multiply; the paper also takes a square root,
a division (counted as a multiply) and a trigonometric call as one cycle."""

MODERN = LatencyProfile("modern", {"add": 4, "mul": 4, "div": 13, "sqrt": 15, "trig": 40, "cmp": 4})
"""Typical x86-64 scalar double latencies (Intel Skylake, as listed in Agner Fog's
instruction tables): ADDSD/SUBSD and MULSD 4, DIVSD 13-14, SQRTSD 15-16,
CMPSD/MAXSD/MINSD 4 (the class takes its slowest member; ANDPD or BLENDVPD are
1-2). There is no SSE sine or arctangent: 40 cycles is an estimate for a libm
call, the low end of what such calls take."""

PROFILES: dict[str, LatencyProfile] = {p.name: p for p in (PAPER_MACHINE, MODERN)}


def load_profile(path: str | Path) -> LatencyProfile:
    """Read a latency profile from a TOML file.

    The file sets every class once, and may name the profile (default: the file's stem)::

        name = "my-dsp"
        [latency]
        add = 3
        mul = 3
        div = 12
        sqrt = 12
        trig = 30
        cmp = 1

    Args:
        path: the TOML file.

    Raises:
        ValueError: the file is not TOML, or a class is unknown or missing, or a
            latency is not a positive integer.
    """
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"{path}: not a TOML file: {e}") from e
    name = data.get("name", path.stem)
    table = data.get("latency")
    if not isinstance(name, str) or not name:
        raise ValueError(f"{path}: 'name' must be a non-empty string")
    if not isinstance(table, dict):
        raise ValueError(f"{path}: needs a [latency] table setting {', '.join(CLASSES)}")
    unknown = sorted(set(table) - set(CLASSES))
    if unknown:
        raise ValueError(
            f"{path}: unknown operation class {', '.join(unknown)}; "
            f"the classes are {', '.join(CLASSES)}"
        )
    missing = [c for c in CLASSES if c not in table]
    if missing:
        raise ValueError(f"{path}: no latency for {', '.join(missing)}")
    for c, v in table.items():
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise ValueError(f"{path}: latency of {c} must be a positive integer, not {v!r}")
    extra = sorted(set(data) - {"name", "latency"})
    if extra:
        raise ValueError(f"{path}: unknown key {', '.join(extra)}")
    return LatencyProfile(name, {c: table[c] for c in CLASSES})


# ---- operands as the schedule reads them -----------------------------------------------


def free_aliases(kernel: Kernel) -> dict[Temp, tuple[float, Operand]]:
    """Every ``SCALE`` temporary as (factor, the operand it scales), chains folded.

    Args:
        kernel: any kernel.
    """
    alias: dict[Temp, tuple[float, Operand]] = {}
    for ins in kernel.body:
        if ins.op is Op.SCALE:
            x, k = ins.args
            factor, base = alias.get(x, (1.0, x)) if isinstance(x, Temp) else (1.0, x)
            alias[ins.dest] = (factor * float(k), base)  # type: ignore[arg-type]
    return alias


def operand_text(a: Operand, alias: Mapping[Temp, tuple[float, Operand]]) -> str:
    """``T[3]``, ``t7``, ``0.5`` or a free scaling folded in: ``-t7``, ``2*T[0]``.

    Args:
        a: the operand.
        alias: the kernel's :func:`free_aliases`.
    """
    factor, base = alias.get(a, (1.0, a)) if isinstance(a, Temp) else (1.0, a)
    if isinstance(base, Input):
        text = f"{base.port}[{base.index}]"
    elif isinstance(base, Temp):
        text = f"t{base.id}"
    else:
        return repr(factor * base)
    if factor == 1.0:
        return text
    if factor == -1.0:
        return f"-{text}"
    return f"{factor:g}*{text}"


_SYMBOL = {Op.ADD: "+", Op.SUB: "-", Op.MUL: "*", Op.DIV: "/", Op.GT: ">", Op.GE: ">="}


def instr_text(ins: Instr, alias: Mapping[Temp, tuple[float, Operand]]) -> str:
    """``t5 = t1 + 2*t3`` or ``t9 = sqrt(t8)``.

    Args:
        ins: a non-free instruction.
        alias: the kernel's :func:`free_aliases`.
    """
    args = [operand_text(a, alias) for a in ins.args]
    if ins.op in _SYMBOL:
        return f"t{ins.dest.id} = {args[0]} {_SYMBOL[ins.op]} {args[1]}"
    return f"t{ins.dest.id} = {ins.op.value}({', '.join(args)})"


# ---- the dependency graph ----------------------------------------------------------------


@dataclass(frozen=True)
class Dag:
    """The dependencies between a kernel's non-free instructions, nodes 0..n-1 in
    program order.

    ``release[i]`` is the earliest issue cycle of node i (ASAP, from 1) and
    ``tail[i]`` the cycles from its issue to the end of the longest path through
    it, its own latency included.
    """

    kernel: Kernel
    profile: LatencyProfile
    instrs: tuple[Instr, ...]
    preds: tuple[tuple[int, ...], ...]
    succs: tuple[tuple[int, ...], ...]
    latency: tuple[int, ...]
    release: tuple[int, ...]
    tail: tuple[int, ...]

    @property
    def work(self) -> int:
        """Instructions that take a processor."""
        return len(self.instrs)

    @property
    def critical_path(self) -> int:
        """Cycles with unlimited processors: the longest latency-weighted path."""
        return max((r + q - 1 for r, q in zip(self.release, self.tail, strict=True)), default=0)

    @property
    def width(self) -> int:
        """The most instructions that ASAP issues in one cycle."""
        levels: dict[int, int] = {}
        for r in self.release:
            levels[r] = levels.get(r, 0) + 1
        return max(levels.values(), default=0)

    def lower_bound(self, processors: int) -> int:
        """max(critical path, ceil(work / P) + the smallest latency - 1).

        Args:
            processors: P >= 1.
        """
        if not self.instrs:
            return 0
        work = math.ceil(self.work / processors) + min(self.latency) - 1
        return max(self.critical_path, work)


def dag(kernel: Kernel, profile: LatencyProfile = PAPER_MACHINE) -> Dag:
    """The dependency graph of ``kernel``'s non-free instructions under ``profile``.

    Args:
        kernel: a kernel that passes :func:`spatialgen.ir.verify`.
        profile: the latencies.
    """
    alias = free_aliases(kernel)
    instrs = tuple(ins for ins in kernel.body if ins.op is not Op.SCALE)
    node = {ins.dest: i for i, ins in enumerate(instrs)}
    preds: list[tuple[int, ...]] = []
    for ins in instrs:
        bases = (alias.get(a, (1.0, a))[1] for a in ins.temps())
        preds.append(tuple(sorted({node[b] for b in bases if isinstance(b, Temp)})))
    succs: list[list[int]] = [[] for _ in instrs]
    for i, before in enumerate(preds):
        for p in before:
            succs[p].append(i)
    latency = tuple(profile.of(ins.op) for ins in instrs)
    release = [1] * len(instrs)
    for i, before in enumerate(preds):
        release[i] = max((release[p] + latency[p] for p in before), default=1)
    tail = [0] * len(instrs)
    for i in reversed(range(len(instrs))):
        tail[i] = latency[i] + max((tail[s] for s in succs[i]), default=0)
    return Dag(
        kernel, profile, instrs, tuple(preds), tuple(tuple(s) for s in succs), latency,
        tuple(release), tuple(tail),
    )  # fmt: skip


# ---- schedules ----------------------------------------------------------------------------


@dataclass(frozen=True)
class Slot:
    """One instruction issued in ``cycle`` on ``processor`` (both from 1)."""

    instr: Instr
    cycle: int
    processor: int


@dataclass(frozen=True)
class Schedule:
    """Which processor issues each non-free instruction, and when.

    ``free`` holds the kernel's ``SCALE`` instructions, which take no slot.
    """

    kernel_name: str
    profile: LatencyProfile
    P: int  # noqa: N815 - the paper's name for the number of processors
    cycles: int
    slots: tuple[Slot, ...]
    free: tuple[Instr, ...] = field(default=())

    def _alias(self) -> dict[Temp, tuple[float, Operand]]:
        return free_aliases(Kernel(self.kernel_name, (), (), self.free, ()))

    def to_json(self) -> str:
        """The schedule as JSON: every slot with its instruction, operands (free
        scalings folded in, as in :func:`operand_text`), cycle and processor."""
        alias = self._alias()
        slots = [
            {
                "instruction": f"t{s.instr.dest.id}",
                "op": s.instr.op.value,
                "operands": [operand_text(a, alias) for a in s.instr.args],
                "cycle": s.cycle,
                "processor": s.processor,
            }
            for s in sorted(self.slots, key=lambda s: (s.cycle, s.processor))
        ]
        return json.dumps(
            {
                "kernel": self.kernel_name,
                "profile": self.profile.name,
                "latency": dict(self.profile.latency),
                "processors": self.P,
                "cycles": self.cycles,
                "slots": slots,
            },
            indent=2,
        )

    def listing(self) -> str:
        """The schedule in the style of the paper's Procedures: one step per cycle,
        the operation issued on each processor, and the processors busy in brackets."""
        alias = self._alias()
        by_cycle: dict[int, list[Slot]] = {}
        for s in self.slots:
            by_cycle.setdefault(s.cycle, []).append(s)
        lines = [
            f"{self.kernel_name}: {self.P} processors, {self.cycles} cycles "
            f"({self.profile.name} latencies)"
        ]
        for c in range(1, self.cycles + 1):
            issued = sorted(by_cycle.get(c, []), key=lambda s: s.processor)
            lines.append(f"{c:3d}. [{len(issued)}]" + ("" if issued else " (waiting)"))
            lines.extend(f"       P{s.processor}: {instr_text(s.instr, alias)}" for s in issued)
        return "\n".join(lines)


def _schedule(d: Dag, processors: int, issue: Mapping[int, int]) -> Schedule:
    """Assemble a :class:`Schedule` from issue cycles, processors in priority order."""
    slots = []
    for c, group in itertools.groupby(sorted(issue, key=lambda i: (issue[i], i)), issue.get):
        for p, i in enumerate(group, start=1):
            slots.append(Slot(d.instrs[i], c, p))  # type: ignore[arg-type]
    cycles = max((issue[i] + d.latency[i] - 1 for i in issue), default=0)
    free = tuple(ins for ins in d.kernel.body if ins.op is Op.SCALE)
    return Schedule(d.kernel.name, d.profile, processors, cycles, tuple(slots), free)


def _check_processors(processors: int) -> None:
    if isinstance(processors, bool) or not isinstance(processors, int) or processors < 1:
        raise ValueError(f"the number of processors must be an integer >= 1, not {processors!r}")


def list_schedule(
    kernel: Kernel, processors: int, profile: LatencyProfile = PAPER_MACHINE
) -> Schedule:
    """Critical-path list scheduling: in every cycle issue the ready instructions
    with the longest path to the end (ties: program order) on the P processors.

    Args:
        kernel: the kernel.
        processors: P >= 1.
        profile: the latencies.
    """
    _check_processors(processors)
    d = dag(kernel, profile)
    return _schedule(d, processors, _list_issue(d, processors))


def _list_issue(d: Dag, processors: int) -> dict[int, int]:
    waiting = [len(ps) for ps in d.preds]
    ready_at = [1] * d.work
    heap = [(-d.tail[i], i) for i in range(d.work) if not d.preds[i]]
    heapq.heapify(heap)
    pending: list[tuple[int, int]] = []  # (ready cycle, node): all predecessors issued
    issue: dict[int, int] = {}
    cycle = 1
    while len(issue) < d.work:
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


def validate(schedule: Schedule, kernel: Kernel) -> None:
    """Check that ``schedule`` runs ``kernel``.

    Args:
        schedule: the schedule.
        kernel: the kernel it claims to run.

    Raises:
        ScheduleError: an instruction is missing, foreign or issued twice, reads a
            value before it is ready, a processor outside 1..P or issuing twice in
            one cycle is used, or ``cycles`` is not when the last result is ready.
    """
    d = dag(kernel, schedule.profile)
    alias = free_aliases(kernel)
    node = {ins: i for i, ins in enumerate(d.instrs)}
    issue: dict[int, int] = {}
    busy: set[tuple[int, int]] = set()
    for s in schedule.slots:
        if s.instr not in node:
            raise ScheduleError(f"t{s.instr.dest.id} is not a costed instruction of {kernel.name}")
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
    last = max((issue[i] + d.latency[i] - 1 for i in issue), default=0)
    if schedule.cycles != last:
        raise ScheduleError(f"the last result is ready in cycle {last}, not {schedule.cycles}")


# ---- the exact optimum: branch and bound ---------------------------------------------------


@dataclass(frozen=True)
class Optimum:
    """The best schedule found, whether it is proved optimal, and the best lower
    bound known (equal to ``schedule.cycles`` when proved)."""

    schedule: Schedule
    proved: bool
    lower_bound: int
    seconds: float


class _Timeout(Exception):
    pass


class _Search:
    """Is there a schedule of at most ``horizon`` cycles? Depth-first, one cycle at a
    time. Every cycle issues min(P, ready) instructions, which loses no schedule
    (an idle processor can always take a ready instruction earlier); the
    instructions due in this cycle (deadline = horizon - tail + 1) go first,
    interchangeable instructions (same successors and latency) are tried in one
    order only, and a state is cut when an instruction cannot meet its deadline,
    when the instructions confined to a window of cycles outnumber its slots, or
    when the same state already failed no later."""

    def __init__(self, d: Dag, processors: int, horizon: int, deadline: float) -> None:
        self.d = d
        self.P = processors
        self.horizon = horizon
        self.deadline = deadline
        self.due = [horizon - q + 1 for q in d.tail]
        self.kind = [(d.succs[i], d.latency[i]) for i in range(d.work)]
        self.failed: dict[tuple[int, tuple[tuple[int, int], ...]], int] = {}
        self.issue: dict[int, int] = {}
        self.ready_at: dict[int, int] = {}
        self.visits = 0

    def run(self) -> dict[int, int] | None:
        return dict(self.issue) if self._step(1) else None

    def _earliest(self, cycle: int) -> list[int] | None:
        """Earliest issue cycle of every node not yet issued (0 for issued ones), or
        None when one misses its deadline."""
        d, est = self.d, [0] * self.d.work
        for i in range(d.work):
            if i in self.issue:
                continue
            e = cycle
            for p in d.preds[i]:
                e = max(e, self.ready_at[p] if p in self.issue else est[p] + d.latency[p])
            if e > self.due[i]:
                return None
            est[i] = e
        return est

    def _fits(self, est: list[int], cycle: int) -> bool:
        """The window test: the nodes that must issue within cycles a..b fit their slots."""
        span = self.horizon - cycle + 1
        count = [[0] * span for _ in range(span)]
        for i in range(self.d.work):
            if i not in self.issue:
                count[est[i] - cycle][self.due[i] - cycle] += 1
        # inside[a][b]: nodes with est >= a and due <= b, built from the last row up
        below = [0] * span
        for a in reversed(range(span)):
            run = 0
            for b in range(span):
                run += count[a][b]
                below[b] += run
                if b >= a and below[b] > self.P * (b - a + 1):
                    return False
        return True

    def _step(self, cycle: int) -> bool:
        if len(self.issue) == self.d.work:
            return True
        self.visits += 1
        if self.visits % 256 == 0 and time.monotonic() > self.deadline:
            raise _Timeout
        flight = tuple(sorted((i, r - cycle) for i, r in self.ready_at.items() if r > cycle))
        key = (sum(1 << i for i in self.issue), flight)
        if self.failed.get(key, self.horizon + 1) <= cycle:
            return False
        est = self._earliest(cycle)
        if est is not None and self._fits(est, cycle):
            ready = [i for i in range(self.d.work) if i not in self.issue and est[i] == cycle]
            ready.sort(key=lambda i: (self.due[i], -self.d.tail[i], i))
            for chosen in self._choices(ready, cycle):
                for i in chosen:
                    self.issue[i] = cycle
                    self.ready_at[i] = cycle + self.d.latency[i]
                if self._step(cycle + 1):
                    return True
                for i in chosen:
                    del self.issue[i], self.ready_at[i]
        self.failed[key] = cycle
        return False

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


def _feasible(d: Dag, processors: int, horizon: int, deadline: float) -> dict[int, int] | None:
    """Issue cycles of a schedule of at most ``horizon`` cycles, or None if there is none.

    Raises:
        _Timeout: the search passed ``deadline`` (a ``time.monotonic()`` value).
    """
    return _Search(d, processors, horizon, deadline).run()


def optimal_schedule(
    kernel: Kernel,
    processors: int,
    profile: LatencyProfile = PAPER_MACHINE,
    time_limit: float = 10.0,
) -> Optimum:
    """The shortest schedule on P processors, by branch and bound.

    The list schedule is the first incumbent; then each horizon from the lower
    bound up is tried until one is feasible. Optimality is proved when the result
    meets the lower bound or every shorter horizon was searched to the end;
    otherwise the best schedule found within ``time_limit`` is returned, not proved.

    Args:
        kernel: the kernel.
        processors: P >= 1.
        profile: the latencies.
        time_limit: seconds of search before giving up the proof.
    """
    _check_processors(processors)
    start = time.monotonic()
    d = dag(kernel, profile)
    best = _list_issue(d, processors)
    best_cycles = max((best[i] + d.latency[i] - 1 for i in best), default=0)
    bound = d.lower_bound(processors)
    proved = True
    try:
        while bound < best_cycles:
            found = _feasible(d, processors, bound, start + time_limit)
            if found is not None:
                best, best_cycles = found, bound
            else:
                bound += 1
    except _Timeout:
        proved = False
    return Optimum(_schedule(d, processors, best), proved, bound, time.monotonic() - start)


@dataclass(frozen=True)
class MinProcessors:
    """The fewest processors found that run the kernel in its critical path, a
    schedule doing so, and whether fewer processors are proved not to suffice."""

    P: int  # noqa: N815
    schedule: Schedule
    proved: bool


def min_processors(
    kernel: Kernel, profile: LatencyProfile = PAPER_MACHINE, time_limit: float = 10.0
) -> MinProcessors:
    """The smallest P whose optimal schedule is as short as the critical path.

    P runs up from ceil(work / critical path); each P is settled by the list
    schedule or by the branch and bound of :func:`optimal_schedule`. The ASAP
    width always suffices. When a P cannot be settled within ``time_limit``
    seconds (for all P together) it is skipped and the result is not proved.

    Args:
        kernel: the kernel.
        profile: the latencies.
        time_limit: seconds of search in all.
    """
    start = time.monotonic()
    d = dag(kernel, profile)
    cp = d.critical_path
    proved = True
    low = max(1, math.ceil(d.work / cp)) if cp else 1
    for p in range(low, max(d.width, low) + 1):
        issue = _list_issue(d, p)
        if max((issue[i] + d.latency[i] - 1 for i in issue), default=0) > cp:
            try:
                found = _feasible(d, p, cp, start + time_limit)
            except _Timeout:
                proved = False
                continue
            if found is None:
                continue
            issue = found
        return MinProcessors(p, _schedule(d, p, issue), proved)
    raise AssertionError("the ASAP width always reaches the critical path")  # pragma: no cover


# ---- normalized operations (Sec. 4.3.4) -----------------------------------------------------

NORMALIZED_STAGES: dict[str, tuple[str, str]] = {
    "ht_apply_normalized": ("ht_normalize", "ht_apply"),
    "ht_compose_normalized": ("ht_compose", "ht_normalize"),
    "ht_inverse_normalized": ("ht_normalize", "ht_inverse"),
    "qv_apply_normalized": ("quat_normalize", "qv_apply"),
    "qv_compose_normalized": ("qv_compose", "quat_normalize"),
    "qv_inverse_normalized": ("quat_normalize", "qv_inverse"),
}
"""The catalogue's normalized operations as (first stage, second stage): apply and
inverse normalize their operand first, compose normalizes its result."""


@dataclass(frozen=True)
class Stage:
    """One stage's figures: the fewest processors found for its critical path."""

    name: str
    procs: int
    cycles: int
    proved: bool


@dataclass(frozen=True)
class Staged:
    """Two stages run one after the other: cycles add, processors take the larger."""

    first: Stage
    second: Stage

    @property
    def procs(self) -> int:
        return max(self.first.procs, self.second.procs)

    @property
    def cycles(self) -> int:
        return self.first.cycles + self.second.cycles

    @property
    def proved(self) -> bool:
        return self.first.proved and self.second.proved


def stage(
    kernel: Kernel, profile: LatencyProfile = PAPER_MACHINE, time_limit: float = 10.0
) -> Stage:
    """A kernel's parallel figures as the paper gives them: (min P, critical path).

    Args:
        kernel: the kernel.
        profile: the latencies.
        time_limit: seconds of search for the processor count.
    """
    m = min_processors(kernel, profile, time_limit)
    return Stage(kernel.name, m.P, m.schedule.cycles, m.proved)


def staged(
    first: Kernel,
    second: Kernel,
    profile: LatencyProfile = PAPER_MACHINE,
    time_limit: float = 10.0,
) -> Staged:
    """The paper's convention for a normalized operation (Sec. 4.3.4): the
    normalization and the operation run as two stages, one after the other.

    Args:
        first: the stage that runs first (the normalization for apply and inverse,
            the operation for compose; see :data:`NORMALIZED_STAGES`).
        second: the stage that runs second.
        profile: the latencies.
        time_limit: seconds of search for each stage's processor count.
    """
    return Staged(stage(first, profile, time_limit), stage(second, profile, time_limit))


def fuse(first: Kernel, second: Kernel, *, normalization_first: bool) -> Kernel:
    """The two stages of a normalized operation as one kernel, to schedule as one DAG.

    The normalization has one input and one output of the same size m; it acts
    on the leading m elements of the operation's first input (when it runs first)
    or of its first output (when it runs second), the other elements passing by.
    The instructions of both stages are kept as they are, so the counts add up.

    Args:
        first: the stage that runs first.
        second: the stage that runs second.
        normalization_first: whether ``first`` is the normalization (apply and
            inverse) or ``second`` is (compose).

    Raises:
        ValueError: the normalization is not one input and one output of one size,
            or the operation's operand is shorter.
    """
    norm, op = (first, second) if normalization_first else (second, first)
    if len(norm.inputs) != 1 or len(norm.outputs) != 1:
        raise ValueError(f"{norm.name}: a normalization has one input and one output")
    size = norm.inputs[0].layout.size
    operand = op.inputs[0] if normalization_first else op.outputs[0]
    if norm.outputs[0].layout.size != size or operand.layout.size < size:
        raise ValueError(f"{norm.name} does not fit {operand.name} of {op.name}")
    body: list[Instr] = []

    def copy(k: Kernel, feed: Mapping[Input, Operand]) -> dict[tuple[str, int], Operand]:
        temps: dict[Temp, Operand] = {}

        def arg(a: Operand) -> Operand:
            if isinstance(a, Temp):
                return temps[a]
            return feed.get(a, a) if isinstance(a, Input) else a

        for ins in k.body:
            temps[ins.dest] = Temp(len(body))
            body.append(Instr(Temp(len(body)), ins.op, tuple(arg(a) for a in ins.args)))
        return {(port, i): arg(a) for port, i, a in k.results}

    name = norm.inputs[0].name
    if normalization_first:
        normed = copy(norm, {Input(name, i): Input(operand.name, i) for i in range(size)})
        feed = {Input(operand.name, i): normed[norm.outputs[0].name, i] for i in range(size)}
        out = copy(op, feed)
    else:
        out = copy(op, {})
        normed = copy(norm, {Input(name, i): out[operand.name, i] for i in range(size)})
        out.update({(operand.name, i): normed[norm.outputs[0].name, i] for i in range(size)})
    results = tuple((p, i, out[p, i]) for p, i, _ in op.results)
    fused = Kernel(
        f"{op.name}_normalized", op.inputs, op.outputs, tuple(body), results, op.doc, op.section
    )
    verify(fused)
    return fused
