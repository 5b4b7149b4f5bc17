"""The cost model: labelled operation counts read off the final IR.

A :class:`Convention` is a named set of counting rules. Two are defined:

``paper`` (the default; Funda & Paul, Secs. 3.2 and 4.2, footnotes 3 and 8)
    * a multiplication by a power of two (doubling, halving) is free;
    * a negation is free;
    * a subtraction is an addition;
    * a division is a multiplication (the paper counts q/|q| as 4 multiplies);
    * sin, cos and atan2 each count one ``trig``;
    * comparisons and selections, which the paper never needs, count apart (``cmp``).

``fma`` (a modern FPU)
    * a negation is free; any other power-of-two scaling is a multiplication;
    * a division counts apart (``div``);
    * a multiplication whose only use is one addition or subtraction fuses
      with it into one ``fma`` (it is then counted in neither ``mul`` nor ``add``);
      an explicit ``FMA`` instruction (the FMA form, :mod:`spatialgen.fuse`) is one
      ``fma`` (under ``paper``: one ``mul`` and one ``add``, as it computes).

The convention also tells the optimizer whether sharing a reciprocal pays
(:meth:`Convention.reciprocal_pays`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

from spatialgen.ir import Kernel, Op, Temp

CLASSES = ("mul", "add", "div", "sqrt", "trig", "fma", "cmp")
_TRIG = frozenset({Op.SIN, Op.COS, Op.ATAN2})
_CMP = frozenset(
    {Op.GT, Op.GE, Op.AND, Op.SELECT, Op.MAX, Op.MIN, Op.ABS, Op.COPYSIGN}
)


@dataclass(frozen=True)
class Counts:
    """Operation counts of one kernel under one convention."""

    mul: int = 0
    add: int = 0
    div: int = 0
    sqrt: int = 0
    trig: int = 0
    fma: int = 0
    cmp: int = 0

    def as_dict(self) -> dict[str, int]:
        return asdict(self)

    @property
    def total(self) -> int:
        return sum(asdict(self).values())

    def summary(self) -> str:
        """``15 mul, 12 add`` with the zero classes left out (``0 ops`` if none)."""
        parts = [f"{v} {k}" for k, v in asdict(self).items() if v]
        return ", ".join(parts) if parts else "0 ops"


@dataclass(frozen=True)
class Convention:
    name: str
    description: str
    division_is_mul: bool
    scaling_is_free: bool
    fuse_multiply_add: bool
    mul_weight: float
    div_weight: float

    def reciprocal_pays(self, uses: int) -> bool:
        """Is ``r = 1/d`` then ``uses`` multiplies cheaper than ``uses`` divisions?"""
        return (uses - 1) * self.div_weight > uses * self.mul_weight

    def count(self, kernel: Kernel) -> Counts:
        """Count the instructions of ``kernel`` under this convention."""
        c = dict.fromkeys(CLASSES, 0)
        for ins in kernel.body:
            op = ins.op
            if op in (Op.ADD, Op.SUB):
                c["add"] += 1
            elif op is Op.MUL:
                c["mul"] += 1
            elif op is Op.DIV:
                c["mul" if self.division_is_mul else "div"] += 1
            elif op is Op.SCALE:
                if not self.scaling_is_free and abs(float(ins.args[1])) != 1.0:  # type: ignore[arg-type]
                    c["mul"] += 1
            elif op is Op.SQRT:
                c["sqrt"] += 1
            elif op in _TRIG:
                c["trig"] += 1
            elif op in _CMP:
                c["cmp"] += 1
            elif op is Op.FMA:
                if self.fuse_multiply_add:
                    c["fma"] += 1
                else:
                    c["mul"] += 1
                    c["add"] += 1
            else:  # pragma: no cover - every Op is classified above
                raise AssertionError(op)
        if self.fuse_multiply_add:
            fused = fusable_pairs(kernel)
            c["fma"] += fused
            c["mul"] -= fused
            c["add"] -= fused
        return Counts(**c)


def fusable_pairs(kernel: Kernel) -> int:
    """Additions that can absorb a multiplication used nowhere else."""
    return len(fusion_pairs(kernel))


def fusion_pairs(kernel: Kernel) -> dict[Temp, Temp]:
    """Each fusable addition or subtraction -> the multiplication it absorbs: the
    first of its operands that is a ``MUL`` read nowhere else (nor an output).
    The one rule both the ``fma`` count and :func:`spatialgen.fuse.fuse` follow, so
    that the count is a fact of the FMA form's code."""
    uses: dict[Temp, int] = {}
    for ins in kernel.body:
        for t in ins.temps():
            uses[t] = uses.get(t, 0) + 1
    for _, _, a in kernel.results:
        if isinstance(a, Temp):
            uses[a] = uses.get(a, 0) + 1
    op_of = {ins.dest: ins.op for ins in kernel.body}
    pairs: dict[Temp, Temp] = {}
    for ins in kernel.body:
        if ins.op not in (Op.ADD, Op.SUB):
            continue
        for t in ins.temps():
            if op_of.get(t) is Op.MUL and uses[t] == 1:
                pairs[ins.dest] = t
                break
    return pairs


PAPER = Convention(
    name="paper",
    description=(
        "Funda & Paul 1988: doubling and negation free, a subtraction is an "
        "addition, a division is a multiplication"
    ),
    division_is_mul=True,
    scaling_is_free=True,
    fuse_multiply_add=False,
    mul_weight=1.0,
    div_weight=1.0,
)
FMA = Convention(
    name="fma",
    description=(
        "modern FPU: negation free, scaling by 2^k a multiply, divisions apart, "
        "a multiply feeding a single add fused into one fma"
    ),
    division_is_mul=False,
    scaling_is_free=False,
    fuse_multiply_add=True,
    mul_weight=1.0,
    div_weight=4.0,
)
CONVENTIONS: dict[str, Convention] = {c.name: c for c in (PAPER, FMA)}
# What paper-form code runs, counted as the FMA form is (negation free, a scaling by
# 2^k a multiply, divisions apart) but with nothing fused: the report's comparison.
UNFUSED = Convention(
    name="unfused",
    description="the fma convention's rules with nothing fused: the operations as run",
    division_is_mul=False,
    scaling_is_free=False,
    fuse_multiply_add=False,
    mul_weight=1.0,
    div_weight=4.0,
)


@dataclass(frozen=True)
class CostedKernel:
    """A kernel with its counts under the paper's convention (stated in its docs)
    and under the build's convention."""

    kernel: Kernel
    paper: Counts
    counts: Counts


def costed(kernel: Kernel, convention: str = "paper") -> CostedKernel:
    """``kernel`` counted under the paper's convention and under ``convention``."""
    return CostedKernel(kernel, PAPER.count(kernel), CONVENTIONS[convention].count(kernel))
