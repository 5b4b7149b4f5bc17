"""Lowering: an operation's sympy expressions to the three-address IR.

sympy's common-subexpression elimination runs first (``sympy.cse``), then each
expression tree is walked bottom-up into instructions through a hash-consing
builder, so a subexpression that appears twice is computed once. Lowering is
naive about signs and powers of two (``a - b`` becomes ``a + (-1)*b``); the
passes of :mod:`spatialgen.optimize` fold them.

Reciprocals that ``cse`` pulls out (``x0 = 1/sqrt(d)``; ``a*x0``, ``b*x0``) are
put back as divisions (``a/sqrt(d)``, ``b/sqrt(d)``), the paper's form of Eq.
(33); whether a shared reciprocal pays is the cost convention's decision, made
by :func:`spatialgen.optimize.share_reciprocals`.
"""

from __future__ import annotations

import sympy as sp

from spatialgen.ir import (
    BOOLEAN,
    Builder,
    Input,
    Kernel,
    Op,
    Operand,
    Temp,
    is_power_of_two,
)
from spatialgen.spec import EPSILON, PRECISIONS, Operation, SpecError

_FUNCTIONS: dict[type[sp.Basic], Op] = {
    sp.sin: Op.SIN,
    sp.cos: Op.COS,
    sp.atan2: Op.ATAN2,
    sp.Abs: Op.ABS,
}
_RELATIONS: dict[type[sp.Basic], tuple[Op, bool]] = {
    sp.StrictGreaterThan: (Op.GT, False),
    sp.GreaterThan: (Op.GE, False),
    sp.StrictLessThan: (Op.GT, True),  # a < b  is  b > a
    sp.LessThan: (Op.GE, True),
}


class _Lowerer:
    def __init__(self, name: str, symbols: dict[sp.Symbol, Operand]) -> None:
        self.name = name
        self.b = Builder()
        self.memo: dict[sp.Basic, Operand] = dict(symbols)
        # cse replacements and let-bindings, lowered when first needed
        self.pending: dict[sp.Symbol, sp.Expr] = {}

    def lower(self, e: sp.Basic) -> Operand:
        if e not in self.memo:
            self.memo[e] = self._lower(e)
        return self.memo[e]

    def _fail(self, e: sp.Basic, why: str) -> SpecError:
        return SpecError(f"operation {self.name!r}: cannot lower {e}: {why}")

    def _lower(self, e: sp.Basic) -> Operand:
        if isinstance(e, sp.Symbol):
            if e in self.pending:
                return self.lower(self.pending[e])
            raise self._fail(e, "the symbol is not an input")
        if e.is_Number:
            if not e.is_finite:
                raise self._fail(e, "the constant is not finite")
            return float(e)
        if e in (sp.pi, sp.E):
            return float(e)
        if isinstance(e, sp.Add):
            return self._chain(Op.ADD, [self.lower(t) for t in e.args])
        if isinstance(e, sp.Mul):
            return self._mul(e)
        if isinstance(e, sp.Pow):
            return self._pow(e.base, e.exp)
        for func, op in _FUNCTIONS.items():
            if isinstance(e, func):
                return self.b.emit(op, *[self.lower(a) for a in e.args])
        if isinstance(e, (sp.Max, sp.Min)):
            op = Op.MAX if isinstance(e, sp.Max) else Op.MIN
            return self._chain(op, [self.lower(a) for a in e.args])
        if isinstance(e, sp.Piecewise):
            return self._piecewise(e)
        if isinstance(e, (sp.And, sp.core.relational.Relational)):
            return self._condition(e)
        raise self._fail(
            e,
            "supported are +, -, *, /, integer and half-integer powers, sqrt, sin, cos, "
            "atan2, Abs, Max, Min and Piecewise",
        )

    def _chain(self, op: Op, operands: list[Operand]) -> Operand:
        acc = operands[0]
        for x in operands[1:]:
            acc = self.b.emit(op, acc, x)
        return acc

    def _scaled(self, value: Operand, coeff: sp.Expr) -> Operand:
        c = float(coeff)
        if c == 1.0:
            return value
        if is_power_of_two(c):
            return self.b.emit(Op.SCALE, value, c)
        return self.b.emit(Op.MUL, value, c)

    def _mul(self, e: sp.Mul) -> Operand:
        coeff, factors = e.as_coeff_mul()
        num: list[Operand] = []
        den: list[Operand] = []
        for f in factors:
            if isinstance(f, sp.Pow) and f.exp.is_negative:
                den.append(self._pow(f.base, -f.exp))
            else:
                num.append(self.lower(f))
        if den and not num:
            # c / d: the coefficient is the numerator, one division.
            return self.b.emit(Op.DIV, float(coeff), self._chain(Op.MUL, den))
        value = self._chain(Op.MUL, num)
        if den:
            value = self.b.emit(Op.DIV, value, self._chain(Op.MUL, den))
        return self._scaled(value, coeff)

    def _pow(self, base: sp.Expr, exp: sp.Expr) -> Operand:
        if exp.is_Integer and exp > 0:
            return self._power(self.lower(base), int(exp))
        if exp == sp.Rational(1, 2):
            return self.b.emit(Op.SQRT, self.lower(base))
        if exp.is_Rational and exp.q == 2 and exp > 0:
            root = self.b.emit(Op.SQRT, self.lower(base))
            return self._power(root, int(exp.p))
        if exp.is_negative:
            return self.b.emit(Op.DIV, 1.0, self._pow(base, -exp))
        raise self._fail(sp.Pow(base, exp), "only integer and half-integer powers lower")

    def _power(self, x: Operand, n: int) -> Operand:
        """x**n by repeated squaring: x**2 is one multiply."""
        if n == 1:
            return x
        half = self._power(x, n // 2)
        sq = self.b.emit(Op.MUL, half, half)
        return self.b.emit(Op.MUL, sq, x) if n % 2 else sq

    def _piecewise(self, e: sp.Piecewise) -> Operand:
        (last, cond), *rest_rev = reversed(e.args)
        if cond is not sp.true:
            raise self._fail(e, "a Piecewise must end with an otherwise branch (cond True)")
        acc = self.lower(last)
        for value, c in rest_rev:
            acc = self.b.emit(Op.SELECT, self._condition(c), self.lower(value), acc)
        return acc

    def _condition(self, c: sp.Basic) -> Operand:
        if isinstance(c, sp.Symbol):  # a condition that cse named
            return self.lower(c)
        if isinstance(c, sp.And):
            return self._chain(Op.AND, [self._condition(a) for a in c.args])
        for rel, (op, swap) in _RELATIONS.items():
            if isinstance(c, rel):
                lhs, rhs = (c.rhs, c.lhs) if swap else (c.lhs, c.rhs)
                return self.b.emit(op, self.lower(lhs), self.lower(rhs))
        raise self._fail(c, "conditions are comparisons (<, <=, >, >=) joined by And")


def _inline_reciprocals(
    replacements: list[tuple[sp.Symbol, sp.Expr]], exprs: list[sp.Expr]
) -> tuple[list[tuple[sp.Symbol, sp.Expr]], list[sp.Expr]]:
    """Substitute back every cse symbol that stands for a negative power."""
    inline: dict[sp.Symbol, sp.Expr] = {}
    kept: list[tuple[sp.Symbol, sp.Expr]] = []
    for sym, value in replacements:
        value = value.xreplace(inline)
        if isinstance(value, sp.Pow) and value.exp.is_negative:
            inline[sym] = value
        else:
            kept.append((sym, value))
    return kept, [e.xreplace(inline) for e in exprs]


def lower(op: Operation, precision: str = "float64") -> Kernel:
    """Trace ``op``, run sympy's CSE and lower to IR (unoptimized), with
    :data:`~spatialgen.spec.EPSILON` bound to the machine epsilon of ``precision``
    (a key of :data:`~spatialgen.spec.PRECISIONS`), so that tolerances follow it."""
    if precision not in PRECISIONS:
        raise SpecError(f"unknown precision {precision!r}; choose from {', '.join(PRECISIONS)}")
    traced = op.trace()
    symbols: dict[sp.Symbol, Operand] = {s: Input(port, i) for s, port, i in traced.inputs}
    eps = {EPSILON: sp.Float(PRECISIONS[precision])}
    exprs = [e.xreplace(eps) for _, e in traced.bindings]
    exprs += [e.xreplace(eps) for _, _, e in traced.outputs]
    replacements, reduced = sp.cse(exprs, order="canonical")
    replacements, reduced = _inline_reciprocals(replacements, list(reduced))
    lw = _Lowerer(op.name, symbols)
    nb = len(traced.bindings)
    lw.pending.update(replacements)
    lw.pending.update((sym, e) for (sym, _), e in zip(traced.bindings, reduced[:nb], strict=True))
    values = [lw.lower(e) for e in reduced[nb:]]
    for v, (port, i, _) in zip(values, traced.outputs, strict=True):
        if isinstance(v, Temp) and lw.b.body[v.id].op in BOOLEAN:
            raise SpecError(f"operation {op.name!r}: output {port}[{i}] is a condition")
    results = tuple((port, i, v) for v, (port, i, _) in zip(values, traced.outputs, strict=True))
    return Kernel(op.name, op.inputs, op.outputs, tuple(lw.b.body), results,
                  op.documentation(), op.section)  # fmt: skip
