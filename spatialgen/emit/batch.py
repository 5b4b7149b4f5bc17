"""What the batched forms of every target share: names, layout signatures, the
float32 printing of literals, and fresh identifiers.

A batched kernel applies the scalar kernel to ``n`` elements. It wraps the
scalar body unchanged (the same instructions, so the same counts); only the
addressing of the operands differs:

* C: ``<name>_batch(n, X, X_stride, ...)``, operand ``X`` of element ``i`` at
  ``X + i * X_stride`` (a stride counts values, not bytes; 0 broadcasts one
  operand to all ``n``), run in blocks of :data:`BLOCK` elements gathered into
  local arrays of components (:func:`blocked`), so that the loop over a block
  vectorizes; ``<name>_soa(n, X, ...)``, operands stored component-major
  (component ``c`` of element ``i`` at ``X[c * n + i]``), whose loop vectorizes
  as it is; and the float32 forms ``<name>_f32``, ``<name>_batch_f32`` and
  ``<name>_soa_f32``;
* Numba: a generalized ufunc per kernel and dtype, whose layout signature names
  each operand's layout, e.g. ``(ht),(vec3)->(vec3)``.

A broadcast input (C: a stride of 0) splits the body (:func:`split`): what depends
on that input alone runs once per batch, the rest per element, in the scalar
order, so the results do not change. The same split is the cost model of "one
transform, N points" (:func:`route_cost`, :func:`break_even`,
:func:`broadcast_markdown`): whether converting the transform first pays, and
from how many points.
"""

from __future__ import annotations

import re
from collections.abc import Collection, Iterable, Mapping
from dataclasses import dataclass

from spatialgen.cost import PAPER, Convention, Counts
from spatialgen.emit.base import FLOAT32, FLOAT64
from spatialgen.emit.body import Assign, Body, Store
from spatialgen.ir import Input, Instr, Kernel, Op, Operand, Temp
from spatialgen.layouts import Port

BATCH_SUFFIX = "_batch"
SOA_SUFFIX = "_soa"
F32_SUFFIX = "_f32"

# Elements per block of a blocked batch loop, by precision: measured (ht_apply,
# qv_apply, the compositions, normalized or not, at N = 1000 on AVX2/AVX-512),
# 8 doubles beat 4 and 16-32 (32 lost up to 1.5x), 16 floats beat 8 and 32.
BLOCK = {FLOAT64: 8, FLOAT32: 16}
# libm functions GCC's loop vectorizer has no vector form of without -ffast-math
# (glibc's libmvec for sin, cos and atan2; fmax and fmin, whose NaN rule no x86
# max instruction follows): a loop calling one stays scalar, and running it in
# blocks would only add copies.
SCALAR_ONLY = frozenset({Op.SIN, Op.COS, Op.ATAN2, Op.MAX, Op.MIN})


# Elements per group of the C batch's transposed path (AVX: one 256-bit vector of
# each precision), and the operations its vector body prints (GCC's and Clang's
# vector arithmetic, and the square root's intrinsic).
LANES = {FLOAT64: 4, FLOAT32: 8}
VECTOR_OPS = frozenset({Op.ADD, Op.SUB, Op.MUL, Op.DIV, Op.SCALE, Op.SQRT})


def transposed(kernel: Kernel) -> bool:
    """Whether the C batch function has the transposed path for ``kernel``: it is
    :func:`blocked`, every instruction is of :data:`VECTOR_OPS`, and every output is
    an instruction's value or an input's (not a literal, which a vector would need
    broadcast)."""
    return (
        blocked(kernel)
        and all(ins.op in VECTOR_OPS for ins in kernel.body)
        and not any(isinstance(value, float) for _, _, value in kernel.results)
    )


def blocked(kernel: Kernel) -> bool:
    """Whether the C batch function runs ``kernel`` in blocks: whether it computes
    anything (a kernel without instructions permutes its inputs: ht_from_mat34,
    whose loops GCC makes copies of), in a loop that vectorizes, as it does unless
    it calls a function of :data:`SCALAR_ONLY`."""
    return bool(kernel.body) and not any(ins.op in SCALAR_ONLY for ins in kernel.body)


def fresh(base: str, taken: Iterable[str]) -> str:
    """``base``, or ``base`` with underscores appended until no name in ``taken`` is it."""
    used = set(taken)
    name = base
    while name in used:
        name += "_"
    return name


def port_names(kernel: Kernel) -> list[str]:
    return [p.name for p in (*kernel.inputs, *kernel.outputs)]


def dim_symbol(port: Port) -> str:
    """The gufunc core-dimension symbol of a port's layout: ``HT`` -> ``ht``."""
    text = re.sub(r"\W", "_", port.layout.name.lower())
    return text if text[:1].isalpha() else f"d{text}"


def layout_phrase(port: Port) -> str:
    """``T: (..., 9) HT [ox, oy, ...]``: how a batched operand is laid out."""
    return f"{port.name}: (..., {port.layout.size}) {port.layout.name} {port.layout.fields}"


def gufunc_signature(kernel: Kernel) -> tuple[str, list[Port]]:
    """The Numba layout signature and the outputs whose layout no input has.

    Numba refuses an output dimension that no input names; for each such output
    the gufunc takes one more input, a shape template of that layout (its
    values are never read), which the generated wrapper supplies.
    """
    in_dims = [dim_symbol(p) for p in kernel.inputs]
    missing: list[Port] = []
    for p in kernel.outputs:
        sym = dim_symbol(p)
        if sym not in in_dims and all(dim_symbol(m) != sym for m in missing):
            missing.append(p)
    ins = [*in_dims, *(dim_symbol(p) for p in missing)]
    outs = [dim_symbol(p) for p in kernel.outputs]
    return ",".join(f"({d})" for d in ins) + "->" + ",".join(f"({d})" for d in outs), missing


def public_signature(kernel: Kernel) -> str:
    """The layout signature as a user reads it, without shape templates:
    ``(qv)->(ht)``; the one to give ``dask.array.apply_gufunc``."""
    ins = ",".join(f"({dim_symbol(p)})" for p in kernel.inputs)
    outs = ",".join(f"({dim_symbol(p)})" for p in kernel.outputs)
    return f"{ins}->{outs}"


def f32_literal(x: float) -> str:
    """A float literal for C's ``float``: ``2.0f``, ``(-1.0f)``."""
    text = repr(float(x)) + "f"
    return f"({text})" if x < 0 else text


# ---- broadcast operands: what a batch computes once --------------------------------------------
#
# When an input is broadcast (one value for every element: a stride of 0), each
# instruction that reads only that input, literals and such instructions gives the
# same value for every element. The C batch functions compute those once, before
# the loop; the loop runs the scalar body's other instructions, in the same order,
# so the results are bit for bit those of the general loop.


@dataclass(frozen=True)
class Split:
    """A kernel's instructions for ``broadcast`` inputs: ``once``, those that depend on
    the broadcast inputs and literals alone, and ``each``, the rest; both in program
    order, together the kernel's body."""

    kernel: Kernel
    broadcast: tuple[str, ...]
    once: tuple[Instr, ...]
    each: tuple[Instr, ...]

    def bodies(self) -> tuple[Body, Body]:
        """What a target prints: the instructions computed once (no stores), and the
        loop's body (the other instructions, then every output's stores)."""
        k = self.kernel
        once = Body(k.name, k, tuple(Assign(ins) for ins in self.once))
        stores = tuple(Store(port, i, a) for port, i, a in k.results)
        each = Body(k.name, k, tuple(Assign(ins) for ins in self.each) + stores)
        return once, each

    def counts(self, convention: Convention = PAPER) -> tuple[Counts, Counts]:
        """The operations computed once per batch and those run per element.

        Under the ``fma`` convention a multiplication computed once cannot fuse
        with an addition in the loop: each part is counted on its own, with the
        uses the other part makes of its values."""
        k = self.kernel
        escaping = [a for ins in self.each for a in ins.temps() if a in self._defined]
        escaping += [a for _, _, a in k.results if isinstance(a, Temp) and a in self._defined]
        # each use outside the part is a use the fma rule must see
        once = k.with_body(self.once, tuple(("", i, a) for i, a in enumerate(escaping)))
        return convention.count(once), convention.count(k.with_body(self.each, k.results))

    @property
    def _defined(self) -> frozenset[Temp]:
        return frozenset(ins.dest for ins in self.once)


def split(kernel: Kernel, broadcast: Collection[str]) -> Split:
    """The instructions of ``kernel`` that depend on the inputs named in
    ``broadcast`` (and literals) alone, read off the IR's dependency graph."""
    fixed: set[Temp] = set()

    def invariant(a: Operand) -> bool:
        if isinstance(a, Input):
            return a.port in broadcast
        return isinstance(a, float) or a in fixed

    once, each = [], []
    for ins in kernel.body:
        if all(invariant(a) for a in ins.args):
            fixed.add(ins.dest)
            once.append(ins)
        else:
            each.append(ins)
    ports = tuple(p.name for p in kernel.inputs if p.name in broadcast)
    return Split(kernel, ports, tuple(once), tuple(each))


# Broadcast specializations a batch function has at most: each is a copy of the body,
# and an operation of many operands (a chain of 32 compositions has 33) made the batch
# C 7.5 MB with one per input, 50 s to compile.
MAX_SPECIALIZED = 4


def broadcast_splits(kernel: Kernel) -> list[Split]:
    """The splits a batch function specializes: one per input, that input alone
    broadcast, the one that computes the most once first (with several inputs
    broadcast, the best of the single ones runs), at most :data:`MAX_SPECIALIZED`
    (those that compute the most once; the first inputs among equals). An input
    with no instruction of its own gets one too: its loads leave the loop, and the
    loop over the other operands, contiguous, has strides the compiler knows
    (qv_apply with T broadcast: 2.5x the hand-written matrix loop at N = 1000
    without, 1.55x with)."""
    splits = [split(kernel, {p.name}) for p in kernel.inputs]
    return sorted(splits, key=lambda s: -len(s.once))[:MAX_SPECIALIZED]


def cost_phrase(s: Split, convention: Convention = PAPER) -> str:
    """``6 mul, 3 add once; 9 mul, 9 add per element`` (``only its loads once`` when
    nothing but the broadcast input's loads leave the loop)."""
    once, each = s.counts(convention)
    first = f"{once.summary()} once" if s.once else "only its loads once"
    return f"{first}; {each.summary()} per element"


# ---- the cost model's verdict: convert a broadcast operator first? -------------------------
#
# One transform applied to N points costs, read off the IR, what its batch computes
# once plus N times what it computes per element. Converting the transform first
# (a QV to an HT, whose rotation matrix then serves every point: the paper's
# trade-off of 15 mul, 15 add per point for the quaternion against 9 mul, 9 add for
# the matrix) adds the conversion's cost once and changes the per-element cost; it
# pays from the break-even N on. Operations count one each (mul, add, sqrt, ...), as
# the paper's ratios do.


@dataclass(frozen=True)
class Route:
    """One way to apply a broadcast operator to N elements: the kernels ``convert``
    run once on it, in order, then ``kernel`` with its input ``port`` broadcast."""

    kernel: str
    port: str
    convert: tuple[str, ...] = ()

    def label(self) -> str:
        steps = [*(f"`{c}` once" for c in self.convert), f"`{self.kernel}` ({self.port} broadcast)"]
        return " + ".join(steps)


@dataclass(frozen=True)
class RouteCost:
    """A route's operations: ``once`` per batch (conversions and hoisted
    instructions), ``each`` per element."""

    route: Route
    once: Counts
    each: Counts

    def total(self, n: int) -> int:
        """Operations for a batch of ``n`` elements."""
        return self.once.total + n * self.each.total


def _add(a: Counts, b: Counts) -> Counts:
    x, y = a.as_dict(), b.as_dict()
    return Counts(**{k: x[k] + y[k] for k in x})


def route_cost(
    route: Route, kernels: Mapping[str, Kernel], convention: Convention = PAPER
) -> RouteCost:
    """What ``route`` costs once and per element, under ``convention``."""
    once, each = split(kernels[route.kernel], {route.port}).counts(convention)
    for name in route.convert:
        once = _add(once, convention.count(kernels[name]))
    return RouteCost(route, once, each)


def break_even(direct: RouteCost, converted: RouteCost) -> int | None:
    """The smallest N from which ``converted`` costs no more operations than
    ``direct``; None when it never does (it costs no less per element)."""
    gain = direct.each.total - converted.each.total  # saved per element
    extra = converted.once.total - direct.once.total  # paid once
    if extra <= 0:
        return 1 if gain >= 0 else None
    if gain <= 0:
        return None
    return max(1, -(-extra // gain))  # ceil(extra / gain)


# "Apply one transform to N points", the transform given as QV or as HT: the route
# in its own representation, and the one that converts it first.
ONE_TO_MANY: tuple[tuple[str, Route, Route], ...] = (
    ("apply, QV given", Route("qv_apply", "T"), Route("ht_apply", "T", ("ht_from_qv",))),
    ("apply, HT given", Route("ht_apply", "T"), Route("qv_apply", "T", ("qv_from_ht",))),
    ("apply normalized, QV given", Route("qv_apply_normalized", "T"),
     Route("ht_apply", "T", ("quat_normalize", "ht_from_qv"))),
    ("apply normalized, HT given", Route("ht_apply_normalized", "T"),
     Route("qv_apply_normalized", "T", ("qv_from_ht",))),
)  # fmt: skip


@dataclass(frozen=True)
class Conversion:
    """A broadcast input a batch function converts first: with ``port`` of ``kernel``
    broadcast and at least ``from_n`` elements it runs ``route`` (its conversions once
    on the input, then its kernel with the converted value broadcast), which costs
    fewer operations from ``from_n`` elements on."""

    kernel: str
    port: str
    route: Route
    from_n: int


def conversions(kernels: Mapping[str, Kernel]) -> dict[str, Conversion]:
    """The routes of :data:`ONE_TO_MANY` a build's batch functions take, by kernel:
    converting first pays from some N on (counted by the paper's rules), every kernel
    of the route is in the build, and the route fits (each conversion takes one input
    and gives one output, in a chain from the broadcast input's layout to the route
    kernel's, whose other operands are the kernel's own)."""
    found = {}
    for _, direct, converted in ONE_TO_MANY:
        names = (direct.kernel, converted.kernel, *converted.convert)
        if not all(name in kernels for name in names) or not _fits(kernels, direct, converted):
            continue
        n = break_even(route_cost(direct, kernels), route_cost(converted, kernels))
        if n is not None:
            found[direct.kernel] = Conversion(direct.kernel, direct.port, converted, n)
    return found


def _fits(kernels: Mapping[str, Kernel], direct: Route, converted: Route) -> bool:
    def others(k: Kernel, port: str) -> list[tuple[str, object]]:
        return [(p.name, p.layout) for p in (*k.inputs, *k.outputs) if p.name != port]

    k, target = kernels[direct.kernel], kernels[converted.kernel]
    layout = next(p.layout for p in k.inputs if p.name == direct.port)
    for name in converted.convert:
        c = kernels[name]
        if len(c.inputs) != 1 or len(c.outputs) != 1 or c.inputs[0].layout != layout:
            return False
        layout = c.outputs[0].layout
    port = next((p for p in target.inputs if p.name == converted.port), None)
    return port is not None and port.layout == layout and (
        others(k, direct.port) == others(target, converted.port))  # fmt: skip


def broadcast_kernels(kernels: Mapping[str, Kernel]) -> list[str]:
    """The apply and compose kernels (of transforms and quaternions) among ``kernels``."""
    words = ("apply", "compose", "quat_rotate", "quat_mul")
    return [name for name in kernels if any(w in name for w in words)]


def broadcast_markdown(kernels: Mapping[str, Kernel], convention: Convention = PAPER) -> str:
    """Two markdown tables: each apply and compose kernel with one input broadcast
    (operations once per batch, and per element), and for one transform applied to
    N points, the break-even N of converting it first.

    Args:
        kernels: the compiled kernels by name (at least those of :data:`ONE_TO_MANY`).
        convention: how operations are counted.
    """
    lines = [f"### One operand broadcast: operations per batch and per element "
             f"({convention.name} convention)", "",
             "| kernel | broadcast | once per batch | per element | scalar kernel |",
             "|---|---|---|---|---|"]  # fmt: skip
    for name in broadcast_kernels(kernels):
        k = kernels[name]
        for p in k.inputs:
            once, each = split(k, {p.name}).counts(convention)
            lines.append(f"| `{name}` | {p.name} | {once.summary()} | {each.summary()} | "
                         f"{convention.count(k).summary()} |")  # fmt: skip
    lines += ["", "### One transform, N points: when converting it first pays", "",
              "| operation | route | once | per element | route, converting first | once | "
              "per element | break-even N |", "|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for label, direct, converted in ONE_TO_MANY:
        if not all(n in kernels for r in (direct, converted) for n in (r.kernel, *r.convert)):
            continue
        d, c = route_cost(direct, kernels, convention), route_cost(converted, kernels, convention)
        n = break_even(d, c)
        lines.append(f"| {label} | {direct.label()} | {d.once.summary()} | {d.each.summary()} | "
                     f"{converted.label()} | {c.once.summary()} | {c.each.summary()} | "
                     f"{'never' if n is None else n} |")  # fmt: skip
    lines += ["", "Break-even N: the fewest points for which converting first costs no more "
              "operations (each mul, add, sqrt, ... one) than the route without it."]  # fmt: skip
    return "\n".join(lines) + "\n"
