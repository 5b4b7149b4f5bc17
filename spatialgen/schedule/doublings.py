"""The paper's own accounting of doublings: a doubling takes a processor slot.

    Kernel --doublings_as_operations(profile)--> Kernel   (same values, SCALE by 2^k -> MUL)
    Kernel --doublings(kernel)-----------------> int      (the SCALEs that would take a slot)

The scheduler takes a ``SCALE`` as free: a doubling or a negation is folded into
the instruction that reads it. Funda & Paul's Procedure 2 instead issues 2u and 2s
on processors of their own (its step 2 issues 7: the three differences of u x v
and the four doublings), and folds only negation into subtractions. To schedule
under that accounting with the scheduler unchanged, the kernel is transformed: a
``SCALE`` whose factor is not +1 or -1 becomes a ``MUL`` by the literal factor;
the product chains it joins are reassociated, so that the doubling falls on the
operand that is ready first (2s before s(u x v)), and equal instructions are
merged, so that 2s and each 2u_i are formed once, as the paper forms them.
"""

from __future__ import annotations

from spatialgen.ir import Builder, Instr, Kernel, Op, Operand, Temp, verify
from spatialgen.machine import PAPER_MACHINE, LatencyProfile
from spatialgen.optimize import eliminate_dead_code
from spatialgen.reassociate import reassociate


def _is_doubling(ins: Instr) -> bool:
    return ins.op is Op.SCALE and abs(float(ins.args[1])) != 1.0  # type: ignore[arg-type]


def _merge_equal(kernel: Kernel) -> Kernel:
    """Rebuild through the hash-consing builder, so that equal instructions are one."""
    b = Builder()
    value: dict[Temp, Operand] = {}

    def arg(a: Operand) -> Operand:
        return value.get(a, a) if isinstance(a, Temp) else a

    for ins in kernel.body:
        value[ins.dest] = b.emit(ins.op, *(arg(a) for a in ins.args))
    results = tuple((port, i, arg(a)) for port, i, a in kernel.results)
    return eliminate_dead_code(kernel.with_body(tuple(b.body), results))


def doublings_as_operations(kernel: Kernel, profile: LatencyProfile = PAPER_MACHINE) -> Kernel:
    """``kernel`` with each doubling (a SCALE by a factor other than +-1) a multiplication.

    A kernel without doublings is returned as it is.

    Args:
        kernel: a kernel that passes :func:`spatialgen.ir.verify`.
        profile: the latencies the product chains are reassociated for.
    """
    if not any(_is_doubling(ins) for ins in kernel.body):
        return kernel
    body = tuple(Instr(i.dest, Op.MUL, i.args) if _is_doubling(i) else i for i in kernel.body)
    out = _merge_equal(reassociate(kernel.with_body(body, kernel.results), profile))
    verify(out)
    return out


def doublings(kernel: Kernel, profile: LatencyProfile = PAPER_MACHINE) -> int:
    """The processor slots the doublings of ``kernel`` take under the paper's accounting.

    Args:
        kernel: a kernel that passes :func:`spatialgen.ir.verify`.
        profile: as for :func:`doublings_as_operations`.
    """
    costed = sum(ins.op is not Op.SCALE for ins in kernel.body)
    doubled = doublings_as_operations(kernel, profile)
    return sum(ins.op is not Op.SCALE for ins in doubled.body) - costed
