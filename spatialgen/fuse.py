"""The FMA form of a kernel: lowered for an FPU with fused multiply-add, in the IR,
so that the emitted code states every fused operation and its results do not
depend on whether a compiler contracts.

    fma_form(kernel) -> Kernel     divisions shared, then fuse
      share_reciprocals   k >= 2 divisions by one divisor -> r = 1/d, k multiplies
                          (where the ``fma`` convention says it pays: it weighs a
                          division 4 multiplies, so from k = 2 on)
      fuse                t = a*b; u = t + c   ->  u = fma(a, b, c)

``fuse`` fuses exactly the pairs :func:`spatialgen.cost.fusion_pairs` names (the
``fma`` convention's count), so the ``fma`` count of a kernel is the number of
``FMA`` instructions of its FMA form. A subtraction fuses with a negated operand:
``t - c`` is ``fma(a, b, -c)`` and ``c - t`` is ``fma(-a, b, c)``, the negation a
free, exact ``SCALE`` by -1 (or a negated literal), so each fused value is the
exact ``a*b +- c`` rounded once.
"""

from __future__ import annotations

from spatialgen.cost import FMA, fusion_pairs
from spatialgen.ir import Instr, Kernel, Op, Operand, Temp, verify
from spatialgen.optimize import eliminate_dead_code, share_reciprocals


def fuse(kernel: Kernel) -> Kernel:
    """Each multiply read only by one addition or subtraction fused into it.

    The other instructions keep their order and operands (no value numbering, so
    no count changes but the fused pairs'); temporaries are renumbered in order.
    """
    pairs = fusion_pairs(kernel)
    absorbed = set(pairs.values())
    defs = {ins.dest: ins for ins in kernel.body}
    body: list[Instr] = []
    new: dict[Temp, Operand] = {}
    negated: dict[Operand, Operand] = {}

    def arg(a: Operand) -> Operand:
        return new[a] if isinstance(a, Temp) else a

    def emit(op: Op, *args: Operand) -> Temp:
        dest = Temp(len(body))
        body.append(Instr(dest, op, args))
        return dest

    def negate(a: Operand) -> Operand:
        if isinstance(a, float):
            return -a
        if a not in negated:
            negated[a] = emit(Op.SCALE, a, -1.0)
        return negated[a]

    for ins in kernel.body:
        if ins.dest in absorbed:
            continue
        mul = pairs.get(ins.dest)
        if mul is None:
            new[ins.dest] = emit(ins.op, *(arg(a) for a in ins.args))
            continue
        a, b = (arg(x) for x in defs[mul].args)
        left, right = ins.args
        if left == mul:  # a*b + right, a*b - right
            other = arg(right)
            new[ins.dest] = emit(Op.FMA, a, b, negate(other) if ins.op is Op.SUB else other)
        elif ins.op is Op.SUB:  # left - a*b = (-a)*b + left: negate a literal if there is one
            a, b = (b, a) if isinstance(b, float) and not isinstance(a, float) else (a, b)
            new[ins.dest] = emit(Op.FMA, negate(a), b, arg(left))
        else:  # left + a*b
            new[ins.dest] = emit(Op.FMA, a, b, arg(left))
    results = tuple((port, i, arg(a)) for port, i, a in kernel.results)
    out = kernel.with_body(tuple(body), results)
    verify(out)
    return out


def lower_divisions(kernel: Kernel) -> Kernel:
    """k >= 2 divisions by one divisor as one reciprocal and k multiplies, where the
    ``fma`` convention says that pays."""
    return eliminate_dead_code(share_reciprocals(kernel, FMA.reciprocal_pays))


def fma_form(kernel: Kernel) -> Kernel:
    """The kernel as the FMA form emits it: divisions shared, then fused."""
    return fuse(lower_divisions(kernel))
