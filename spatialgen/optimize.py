"""Optimization passes over the IR, applied in this order until nothing changes:

1. ``fold``: push negations and scalings by powers of two outward and absorb
   them (``a + (-1)*b`` -> ``a - b``, ``(2a)(2b)`` -> ``4(ab)``, ``-(-a)`` -> ``a``),
   fold constant arithmetic; rebuilding through the hash-consing builder numbers
   values, so equal computations merge (global value numbering).
2. ``share_reciprocals`` (only where the cost convention says it pays):
   ``a/d, b/d`` -> ``r = 1/d; a*r, b*r``.
3. ``eliminate_dead_code``: drop what no output needs, and renumber temporaries
   densely in program order.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from spatialgen.ir import (
    Builder,
    Input,
    Instr,
    Kernel,
    Op,
    Operand,
    Temp,
    is_power_of_two,
    verify,
)

_FOLD_CONSTANT: dict[Op, Callable[..., float]] = {
    Op.ADD: lambda a, b: a + b,
    Op.SUB: lambda a, b: a - b,
    Op.MUL: lambda a, b: a * b,
    Op.SQRT: math.sqrt,
    Op.SIN: math.sin,
    Op.COS: math.cos,
    Op.ATAN2: math.atan2,
}

Scaled = tuple[float, Operand]  # (power-of-two factor, unscaled operand)


class _Folder:
    def __init__(self) -> None:
        self.b = Builder()
        self.value: dict[Temp, Scaled] = {}

    def decompose(self, a: Operand) -> Scaled:
        if isinstance(a, float):
            if is_power_of_two(a):
                return (a, 1.0)
            return (math.copysign(1.0, a), abs(a))
        if isinstance(a, Input):
            return (1.0, a)
        return self.value[a]

    def materialize(self, s: Scaled) -> Operand:
        k, x = s
        if isinstance(x, float):
            return k * x
        return x if k == 1.0 else self.b.emit(Op.SCALE, x, k)

    def emit(self, op: Op, *args: Operand) -> Scaled:
        if all(isinstance(a, float) for a in args) and op in _FOLD_CONSTANT:
            return self.decompose(float(_FOLD_CONSTANT[op](*args)))
        # x * 1 and x / 1 are x. ``x`` is an operand of the rebuilt program here,
        # so only a literal may go back through ``decompose``.
        if op is Op.MUL and 1.0 in args:
            other = args[1] if args[0] == 1.0 else args[0]
            return self.decompose(other) if isinstance(other, float) else (1.0, other)
        if op is Op.DIV and args[1] == 1.0:
            x = args[0]
            return self.decompose(x) if isinstance(x, float) else (1.0, x)
        return (1.0, self.b.emit(op, *args))

    def add(self, a: Scaled, b: Scaled, negate_b: bool) -> Scaled:
        (ka, xa), (kb, xb) = a, b
        if negate_b:
            kb = -kb
        if abs(ka) == abs(kb):
            m = abs(ka)
        else:  # keep the magnitudes on the operands, fold only the signs
            m = 1.0
            xa = self.materialize((abs(ka), xa))
            xb = self.materialize((abs(kb), xb))
        if ka > 0 and kb > 0:
            k, v = self.emit(Op.ADD, xa, xb)
            return (k * m, v)
        if ka > 0:
            k, v = self.emit(Op.SUB, xa, xb)
            return (k * m, v)
        if kb > 0:
            k, v = self.emit(Op.SUB, xb, xa)
            return (k * m, v)
        k, v = self.emit(Op.ADD, xa, xb)
        return (-k * m, v)

    def rewrite(self, ins: Instr) -> Scaled:
        op = ins.op
        parts = [self.decompose(a) for a in ins.args]
        if op is Op.SCALE:
            k, x = parts[0]
            return (k * float(ins.args[1]), x)  # type: ignore[arg-type]
        if op in (Op.ADD, Op.SUB):
            return self.add(parts[0], parts[1], negate_b=op is Op.SUB)
        if op in (Op.MUL, Op.DIV):
            (ka, xa), (kb, xb) = parts
            k, v = self.emit(op, xa, xb)
            return (k * (ka * kb if op is Op.MUL else ka / kb), v)
        if op is Op.ABS:
            k, x = parts[0]
            kk, v = self.emit(Op.ABS, x)
            return (abs(k) * kk, v)
        if op is Op.SQRT:
            k, x = parts[0]
            root = math.sqrt(k) if k > 0 else 0.0
            if is_power_of_two(root):  # sqrt(4^n x) = 2^n sqrt(x)
                kk, v = self.emit(Op.SQRT, x)
                return (root * kk, v)
        return self.emit(op, *[self.materialize(p) for p in parts])


def fold(kernel: Kernel) -> Kernel:
    """Fold negations, power-of-two scalings and constants; number values."""
    f = _Folder()
    for ins in kernel.body:
        f.value[ins.dest] = f.rewrite(ins)
    results = tuple(
        (port, i, f.materialize(f.decompose(a))) for port, i, a in kernel.results
    )
    return kernel.with_body(tuple(f.b.body), results)


def share_reciprocals(kernel: Kernel, pays: Callable[[int], bool]) -> Kernel:
    """Replace k >= 2 divisions by the same divisor with one reciprocal and k
    multiplications, where ``pays(k)`` says that is cheaper."""
    uses: dict[Operand, int] = {}
    for ins in kernel.body:
        if ins.op is Op.DIV and ins.args[0] != 1.0:
            uses[ins.args[1]] = uses.get(ins.args[1], 0) + 1
    shared = {d for d, k in uses.items() if k >= 2 and pays(k)}
    if not shared:
        return kernel
    b = Builder()
    alias: dict[Temp, Operand] = {}

    def arg(a: Operand) -> Operand:
        return alias.get(a, a) if isinstance(a, Temp) else a

    for ins in kernel.body:
        args = tuple(arg(a) for a in ins.args)
        if ins.op is Op.DIV and ins.args[1] in shared and args[0] != 1.0:
            alias[ins.dest] = b.emit(Op.MUL, args[0], b.emit(Op.DIV, 1.0, args[1]))
        else:
            alias[ins.dest] = b.emit(ins.op, *args)
    results = tuple((port, i, arg(a)) for port, i, a in kernel.results)
    return kernel.with_body(tuple(b.body), results)


def eliminate_dead_code(kernel: Kernel) -> Kernel:
    """Keep the instructions the outputs need, renumbered 0..n-1 in order."""
    live: set[Temp] = {a for _, _, a in kernel.results if isinstance(a, Temp)}
    for ins in reversed(kernel.body):
        if ins.dest in live:
            live.update(ins.temps())
    rename: dict[Temp, Temp] = {}

    def arg(a: Operand) -> Operand:
        return rename[a] if isinstance(a, Temp) else a

    body: list[Instr] = []
    for ins in kernel.body:
        if ins.dest in live:
            rename[ins.dest] = Temp(len(body))
            body.append(Instr(rename[ins.dest], ins.op, tuple(arg(a) for a in ins.args)))
    results = tuple((port, i, arg(a)) for port, i, a in kernel.results)
    return kernel.with_body(tuple(body), results)


def optimize(kernel: Kernel, reciprocal_pays: Callable[[int], bool] | None = None) -> Kernel:
    """Run the passes to a fixed point and check the IR invariants."""
    for _ in range(20):
        before = kernel
        kernel = fold(kernel)
        if reciprocal_pays is not None:
            kernel = share_reciprocals(kernel, reciprocal_pays)
        kernel = eliminate_dead_code(kernel)
        if kernel == before:
            break
    verify(kernel)
    return kernel
