"""Schedules as text: operands, instructions, the listing and the JSON.

    operand_text   T[3]  t7  0.5  -t7  2.0*T[0]     (a free scaling folded into its reader)
    instr_text     t5 = t1 + 2.0*t3,  t9 = sqrt(t8)
    listing        one step per cycle, as the paper's Procedures, then the outputs
    schedule_json  every slot and every output element: enough to run the schedule alone

Every number is printed with ``repr``, which reads back as the same float.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from typing import TYPE_CHECKING

from spatialgen.ir import Input, Instr, Kernel, Op, Operand, Temp
from spatialgen.schedule.graph import free_aliases

if TYPE_CHECKING:  # the schedule's methods call in here
    from spatialgen.schedule.model import Schedule, Slot


def operand_text(a: Operand, alias: Mapping[Temp, tuple[float, Operand]]) -> str:
    """``T[3]``, ``t7``, ``0.5`` or a free scaling folded in: ``-t7``, ``2.0*T[0]``.

    Args:
        a: the operand.
        alias: the kernel's :func:`~spatialgen.schedule.graph.free_aliases`.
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
    return f"{factor!r}*{text}"


_SYMBOL = {Op.ADD: "+", Op.SUB: "-", Op.MUL: "*", Op.DIV: "/", Op.GT: ">", Op.GE: ">="}


def instr_text(ins: Instr, alias: Mapping[Temp, tuple[float, Operand]]) -> str:
    """``t5 = t1 + 2.0*t3`` or ``t9 = sqrt(t8)``.

    Args:
        ins: a non-free instruction.
        alias: the kernel's :func:`~spatialgen.schedule.graph.free_aliases`.
    """
    args = [operand_text(a, alias) for a in ins.args]
    if ins.op in _SYMBOL:
        return f"t{ins.dest.id} = {args[0]} {_SYMBOL[ins.op]} {args[1]}"
    return f"t{ins.dest.id} = {ins.op.value}({', '.join(args)})"


def _outputs(kernel: Kernel, alias: Mapping[Temp, tuple[float, Operand]]) -> dict[str, list[str]]:
    """Each output port's elements, in order, as the operands they take."""
    taken = {(port, i): a for port, i, a in kernel.results}
    return {
        p.name: [operand_text(taken[p.name, i], alias) for i in range(p.layout.size)]
        for p in kernel.outputs
    }


def listing(schedule: Schedule) -> str:
    """The schedule in the style of the paper's Procedures: one step per cycle, the
    operation issued on each processor, the processors busy in brackets (a run of
    cycles that issue nothing is one line), then what each output takes.

    Args:
        schedule: the schedule.
    """
    alias = free_aliases(schedule.kernel)
    by_cycle: dict[int, list[Slot]] = {}
    for s in schedule.slots:
        by_cycle.setdefault(s.cycle, []).append(s)
    lines = [
        f"{schedule.kernel_name}: {schedule.P} processors, {schedule.cycles} cycles "
        f"({schedule.profile.name} latencies)"
    ]
    c = 1
    while c <= schedule.cycles:
        if c not in by_cycle:
            last = min((k for k in by_cycle if k > c), default=schedule.cycles + 1) - 1
            steps = f"{c:3d}" if last == c else f"{c:3d}-{last}"
            lines.append(f"{steps}. [0] (waiting)")
            c = last + 1
            continue
        issued = sorted(by_cycle[c], key=lambda s: s.processor)
        lines.append(f"{c:3d}. [{len(issued)}]")
        lines.extend(f"       P{s.processor}: {instr_text(s.instr, alias)}" for s in issued)
        c += 1
    for port, elements in _outputs(schedule.kernel, alias).items():
        lines.append(f"  {port} = [{', '.join(elements)}]")
    return "\n".join(lines)


def schedule_json(schedule: Schedule) -> str:
    """The schedule as JSON, enough to run it without the kernel.

    ``inputs`` gives each input port's size; ``slots`` every issued instruction
    with its op, operands, cycle and processor; ``outputs`` the operand each output
    element takes, in order; ``latency`` the cycles of each class of op (see
    :data:`spatialgen.machine.OP_CLASS`); ``proved`` whether no schedule on
    ``processors`` processors is shorter. An operand is ``t<id>`` (the result of a
    slot), ``<port>[<index>]`` (an input element) or a number, and a free scaling is
    folded into it as ``-x`` or ``<factor>*x``; numbers read back exactly.

    Args:
        schedule: the schedule.
    """
    alias = free_aliases(schedule.kernel)
    slots = [
        {
            "instruction": f"t{s.instr.dest.id}",
            "op": s.instr.op.value,
            "operands": [operand_text(a, alias) for a in s.instr.args],
            "cycle": s.cycle,
            "processor": s.processor,
        }
        for s in sorted(schedule.slots, key=lambda s: (s.cycle, s.processor))
    ]
    return json.dumps(
        {
            "kernel": schedule.kernel_name,
            "profile": schedule.profile.name,
            "latency": dict(schedule.profile.latency),
            "processors": schedule.P,
            "cycles": schedule.cycles,
            "proved": schedule.proved,
            "inputs": {p.name: p.layout.size for p in schedule.kernel.inputs},
            "slots": slots,
            "outputs": _outputs(schedule.kernel, alias),
        },
        indent=2,
    )
