"""The target-neutral body of a kernel, built once per kernel and form, printed by
every target its own way.

    Body(name, kernel, lines, unread)
      lines: (Assign(instr, note) | Comment(text) | Store(port, index, value) ...)

``sequential(kernel)`` is the kernel in program order; ``scheduled(schedule)`` the
same instructions in the order of a parallel schedule: one block per cycle,
opened by ``cycle c: k busy``, each statement noting its processor. A free
``SCALE`` (negation, doubling) takes no slot; it follows the block that computes
its operand (it comes before cycle 1 when its operand is an input), so that
every statement reads values already computed. The output stores come last.
Both orders hold exactly the kernel's instructions, so both cost the same.
"""

from __future__ import annotations

from dataclasses import dataclass

from spatialgen.ir import Input, Instr, Kernel, Op, Operand, Temp
from spatialgen.schedule import Schedule, Slot, validate


@dataclass(frozen=True)
class Assign:
    """One instruction; ``note`` says where it runs (``P3``, ``free``) or is empty."""

    instr: Instr
    note: str = ""


@dataclass(frozen=True)
class Comment:
    text: str


@dataclass(frozen=True)
class Store:
    """Element ``index`` of output ``port`` takes ``value``."""

    port: str
    index: int
    value: Operand


Line = Assign | Comment | Store


@dataclass(frozen=True)
class Body:
    """What one emitted function executes: its name, the kernel it computes, its
    lines, and the inputs it never reads (C must mention them, or -Wextra warns)."""

    name: str
    kernel: Kernel
    lines: tuple[Line, ...]

    @property
    def unread(self) -> tuple[str, ...]:
        read = {a.port for ins in self.kernel.body for a in ins.args if isinstance(a, Input)}
        read |= {a.port for _, _, a in self.kernel.results if isinstance(a, Input)}
        return tuple(p.name for p in self.kernel.inputs if p.name not in read)


def _stores(kernel: Kernel) -> list[Line]:
    return [Store(port, i, a) for port, i, a in kernel.results]


def sequential(kernel: Kernel, name: str | None = None) -> Body:
    """The kernel's instructions in program order, then its stores.

    Args:
        kernel: the optimized kernel.
        name: the emitted function's name (default: the kernel's).
    """
    lines: list[Line] = [Assign(ins) for ins in kernel.body]
    return Body(name or kernel.name, kernel, tuple(lines + _stores(kernel)))


def scheduled_name(kernel: Kernel, procs: int) -> str:
    """``<kernel>_p<P>``, the name of a scheduled kernel and the stem of its listings."""
    return f"{kernel.name}_p{procs}"


def scheduled(kernel: Kernel, schedule: Schedule) -> Body:
    """The kernel's instructions in the order ``schedule`` issues them.

    Args:
        kernel: the optimized kernel the schedule runs.
        schedule: a valid schedule of it.

    Raises:
        ScheduleError: the schedule does not run this kernel.
    """
    validate(schedule, kernel)
    computed_in: dict[Temp, int] = {s.instr.dest: s.cycle for s in schedule.slots}
    free_after: dict[int, list[Line]] = {}
    for ins in kernel.body:  # program order keeps a scaling of a scaling after its operand
        if ins.op is Op.SCALE:
            base = ins.args[0]
            cycle = computed_in.get(base, 0) if isinstance(base, Temp) else 0
            computed_in[ins.dest] = cycle
            free_after.setdefault(cycle, []).append(Assign(ins, "free"))
    by_cycle: dict[int, list[Slot]] = {}
    for s in schedule.slots:
        by_cycle.setdefault(s.cycle, []).append(s)
    lines: list[Line] = []
    if free_after.get(0):
        lines += [Comment("free scalings of the inputs"), *free_after[0]]
    idle = 0  # a run of cycles that issue nothing (waiting on latencies) is one line
    for c in range(1, schedule.cycles + 1):
        issued = sorted(by_cycle.get(c, []), key=lambda s: s.processor)
        if not issued and not free_after.get(c):
            idle += 1
            continue
        if idle:
            lines.append(Comment(f"cycles {c - idle}-{c - 1}: waiting"))
            idle = 0
        lines.append(Comment(f"cycle {c}: {len(issued)} busy"))
        lines += [Assign(s.instr, f"P{s.processor}") for s in issued]
        lines += free_after.get(c, [])
    if idle:
        lines.append(Comment(f"cycles {schedule.cycles - idle + 1}-{schedule.cycles}: waiting"))
    lines.append(Comment("outputs"))
    return Body(scheduled_name(kernel, schedule.P), kernel, tuple(lines + _stores(kernel)))
