"""The straight-line, three-address IR that every later stage reads.

    Kernel(name, inputs: (Port...), outputs: (Port...), body: (Instr...),
           results: ((port, index, Operand)...), doc, section)
      Instr(dest: Temp, op: Op, args: (Operand...))
        Operand = Input(port, index) | Temp(id) | float (a literal)

Each instruction defines one temporary from operands defined earlier (or
inputs, or literals); ``results`` says which operand each output element takes.
``SCALE`` multiplies by a literal power of two, of either sign (``-1`` is a
negation); it is free under the paper's convention and printed as ``-x`` or
``2.0 * x``. ``FMA`` (args: a, b, c) is ``a*b + c`` rounded once (C99's ``fma``);
only :mod:`spatialgen.fuse` makes it, for the FMA form. The emitters print exactly
``body`` and ``results``, and the cost model counts exactly ``body``.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Iterator
from dataclasses import dataclass

from spatialgen.layouts import Port


class Op(enum.Enum):
    ADD = "add"
    SUB = "sub"
    MUL = "mul"
    DIV = "div"
    SCALE = "scale"  # x * literal power of two (args: x, factor)
    SQRT = "sqrt"
    SIN = "sin"
    COS = "cos"
    ATAN2 = "atan2"
    GT = "gt"  # 1.0 if a > b else 0.0, feeding SELECT only
    GE = "ge"
    AND = "and"
    SELECT = "select"  # args: condition, value if true, value if false
    MAX = "max"
    MIN = "min"
    ABS = "abs"
    COPYSIGN = "copysign"
    FMA = "fma"  # a * b + c, one rounding (args: a, b, c)


COMMUTATIVE = frozenset({Op.ADD, Op.MUL, Op.AND, Op.MAX, Op.MIN})
ARITY = {
    Op.ADD: 2, Op.SUB: 2, Op.MUL: 2, Op.DIV: 2, Op.SCALE: 2, Op.SQRT: 1, Op.SIN: 1,
    Op.COS: 1, Op.ATAN2: 2, Op.GT: 2, Op.GE: 2, Op.AND: 2, Op.SELECT: 3, Op.MAX: 2,
    Op.MIN: 2, Op.ABS: 1, Op.COPYSIGN: 2, Op.FMA: 3,
}  # fmt: skip
BOOLEAN = frozenset({Op.GT, Op.GE, Op.AND})


@dataclass(frozen=True, order=True)
class Input:
    """Element ``index`` of input argument ``port``."""

    port: str
    index: int


@dataclass(frozen=True, order=True)
class Temp:
    """A temporary defined by exactly one instruction."""

    id: int


Operand = Input | Temp | float


@dataclass(frozen=True)
class Instr:
    dest: Temp
    op: Op
    args: tuple[Operand, ...]

    def temps(self) -> Iterator[Temp]:
        """The temporaries this instruction reads."""
        return (a for a in self.args if isinstance(a, Temp))


@dataclass(frozen=True)
class Kernel:
    name: str
    inputs: tuple[Port, ...]
    outputs: tuple[Port, ...]
    body: tuple[Instr, ...]
    results: tuple[tuple[str, int, Operand], ...]
    doc: str = ""
    section: str = ""

    def with_body(
        self, body: tuple[Instr, ...], results: tuple[tuple[str, int, Operand], ...]
    ) -> Kernel:
        return Kernel(self.name, self.inputs, self.outputs, body, results, self.doc, self.section)


def operand_key(a: Operand) -> tuple[int, str, int, float]:
    """A total order on operands, for canonical commutative operand order."""
    if isinstance(a, float):
        return (0, "", 0, a)
    if isinstance(a, Input):
        return (1, a.port, a.index, 0.0)
    return (2, "", a.id, 0.0)


class Builder:
    """Appends instructions, reusing an existing temporary for a repeated (op, args)."""

    def __init__(self) -> None:
        self.body: list[Instr] = []
        self._seen: dict[tuple[Op, tuple[Operand, ...]], Temp] = {}

    def emit(self, op: Op, *args: Operand) -> Temp:
        if op in COMMUTATIVE:
            args = tuple(sorted(args, key=operand_key))
        key = (op, args)
        if key not in self._seen:
            dest = Temp(len(self.body))
            self.body.append(Instr(dest, op, args))
            self._seen[key] = dest
        return self._seen[key]


class IRError(ValueError):
    """A kernel that breaks the IR's invariants (a bug in a pass, not in user input)."""


def is_power_of_two(x: float) -> bool:
    """True for +-2**k, k any integer (so 0.5 and -1 count)."""
    if x == 0 or not math.isfinite(x):
        return False
    mantissa, _ = math.frexp(abs(x))
    return mantissa == 0.5


def verify(kernel: Kernel) -> None:
    """Check the invariants every stage relies on: single definition, defined
    before use, arity, SCALE by a power of two, every output element set once."""
    defined: set[Temp] = set()
    sizes = {p.name: p.layout.size for p in kernel.inputs}

    def check(a: Operand, where: str) -> None:
        if isinstance(a, Temp) and a not in defined:
            raise IRError(f"{kernel.name}: {where} reads {a} before it is defined")
        if isinstance(a, Input) and not (a.port in sizes and 0 <= a.index < sizes[a.port]):
            raise IRError(f"{kernel.name}: {where} reads unknown input {a}")

    for ins in kernel.body:
        if ins.dest in defined:
            raise IRError(f"{kernel.name}: {ins.dest} is defined twice")
        if len(ins.args) != ARITY[ins.op]:
            raise IRError(f"{kernel.name}: {ins.op.value} takes {ARITY[ins.op]} operands")
        if ins.op is Op.SCALE and not (
            isinstance(ins.args[1], float) and is_power_of_two(ins.args[1])
        ):
            raise IRError(f"{kernel.name}: SCALE by {ins.args[1]!r}, not a power of two")
        for a in ins.args:
            check(a, f"{ins.dest}")
        defined.add(ins.dest)
    expected = {(p.name, i) for p in kernel.outputs for i in range(p.layout.size)}
    got = [(port, i) for port, i, _ in kernel.results]
    if sorted(got) != sorted(expected) or len(set(got)) != len(got):
        raise IRError(f"{kernel.name}: results do not set every output element exactly once")
    for port, i, a in kernel.results:
        check(a, f"{port}[{i}]")
