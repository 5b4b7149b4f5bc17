"""A register machine that runs a :class:`~spatialgen.schedule.Schedule` cycle by cycle.

    inputs {port: array}  --simulate(schedule)-->  outputs {port: array}
        registers: Temp -> (value, cycle it is ready)
        cycle 1..cycles:  each slot reads its operands (refused if not ready),
                          computes on its processor (refused if the processor is
                          taken), writes a register ready ``latency`` cycles later

Inputs are arrays whose first axis is the element index of the port (``T`` of
an HT is ``(9,)`` or ``(9, n)`` for n cases at once); outputs have the same
trailing shape. Values are numpy float64. A free ``SCALE`` is read as its
operand times its factor, ready when its operand is. The simulator checks the
schedule as it runs it, independently of :func:`~spatialgen.schedule.validate`.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from spatialgen.evaluate import OPERATIONS
from spatialgen.ir import Input, Instr, Kernel, Op, Operand, Temp
from spatialgen.schedule.graph import free_aliases
from spatialgen.schedule.model import Schedule, ScheduleError

Array = np.ndarray


def _inputs(kernel: Kernel, inputs: Mapping[str, Array]) -> dict[str, Array]:
    values = {}
    for port in kernel.inputs:
        if port.name not in inputs:
            raise ValueError(f"{kernel.name}: no value for input {port.name!r}")
        x = np.asarray(inputs[port.name], dtype=np.float64)
        if x.ndim == 0 or x.shape[0] != port.layout.size:
            raise ValueError(
                f"{kernel.name}: input {port.name!r} needs {port.layout.size} elements on its "
                f"first axis, got shape {x.shape}"
            )
        values[port.name] = x
    shapes = {x.shape[1:] for x in values.values()}
    if len(shapes) > 1:
        raise ValueError(f"{kernel.name}: the inputs' trailing shapes differ: {sorted(shapes)}")
    return values


def simulate(schedule: Schedule, inputs: Mapping[str, Array]) -> dict[str, Array]:
    """Run ``schedule`` on its P processors and return its kernel's outputs.

    Args:
        schedule: the schedule to run (its kernel gives the free scalings and the
            outputs).
        inputs: an array per input port, first axis the port's elements.

    Raises:
        ScheduleError: an instruction reads a value not yet computed or not ready
            after its latency, a processor outside 1..P or issuing twice in a cycle
            is used, an instruction is foreign to the kernel or issued twice, or an
            output is not ready when the schedule ends.
        ValueError: an input is missing or has the wrong shape.
    """
    kernel = schedule.kernel
    ports = _inputs(kernel, inputs)
    trailing = next(iter(ports.values())).shape[1:] if ports else ()
    alias = free_aliases(kernel)
    costed = {ins for ins in kernel.body if ins.op is not Op.SCALE}
    registers: dict[Temp, tuple[Array, int]] = {}

    def read(a: Operand, cycle: int, reader: str) -> Array:
        factor, base = alias.get(a, (1.0, a)) if isinstance(a, Temp) else (1.0, a)
        if isinstance(base, float):
            return np.full(trailing, factor * base)
        if isinstance(base, Input):
            return factor * ports[base.port][base.index]
        if base not in registers:
            raise ScheduleError(f"{reader} in cycle {cycle} reads t{base.id}, never computed")
        value, ready = registers[base]
        if ready > cycle:
            raise ScheduleError(
                f"{reader} in cycle {cycle} reads t{base.id}, not ready before cycle {ready}"
            )
        return value if factor == 1.0 else factor * value

    by_cycle: dict[int, list[tuple[int, Instr]]] = {}
    for s in schedule.slots:
        if not 1 <= s.cycle <= schedule.cycles:
            raise ScheduleError(f"t{s.instr.dest.id} is issued in cycle {s.cycle}, outside 1..")
        by_cycle.setdefault(s.cycle, []).append((s.processor, s.instr))
    for cycle in sorted(by_cycle):  # a cycle that issues nothing changes nothing
        busy: set[int] = set()
        for processor, ins in sorted(by_cycle[cycle], key=lambda x: x[0]):
            who = f"t{ins.dest.id} on processor {processor}"
            if not 1 <= processor <= schedule.P:
                raise ScheduleError(f"{who}: there are only processors 1..{schedule.P}")
            if processor in busy:
                raise ScheduleError(f"{who}: the processor already issued in cycle {cycle}")
            if ins not in costed:
                raise ScheduleError(f"{who}: not a costed instruction of {kernel.name}")
            if ins.dest in registers:
                raise ScheduleError(f"{who}: t{ins.dest.id} is computed twice")
            busy.add(processor)
            args = [read(a, cycle, who) for a in ins.args]
            value = np.asarray(OPERATIONS[ins.op](*args), dtype=np.float64)
            registers[ins.dest] = (value, cycle + schedule.profile.of(ins.op))
    outputs = {p.name: np.empty((p.layout.size, *trailing)) for p in kernel.outputs}
    for port, i, a in kernel.results:
        outputs[port][i] = read(a, schedule.cycles + 1, f"output {port}[{i}]")
    return outputs
