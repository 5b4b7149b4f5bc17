"""The C99 target, libm only, usable from C++:

    c/<package>.h, .c                     the scalar kernels, in double
    c/<package>_batch.h, .c               k_f32 (float), k_batch and k_batch_f32: the scalar
                                          body looped over n elements, each operand with its
                                          own element stride (0 broadcasts it), in blocks
                                          whose loop the compiler vectorizes, which OpenMP
                                          can split; k_soa and k_soa_f32: the same over
                                          operands stored component-major (X[c * n + i])
    c/<package>_scheduled.h, .c           k_p<P>: the kernel in the order of a schedule

Every exported name carries the build's C prefix (``ctx.c_symbol``; by default the
package's name: ``spatialkernels_qv_apply``), so the kernels link beside other code.

Inputs are ``const double *<PKG>_RESTRICT``, outputs ``double *<PKG>_RESTRICT`` (so an
output must not alias an input; the header's macro spells ``restrict`` in C and
``__restrict`` in C++), no allocation, one ``const`` local per instruction.
"""

from __future__ import annotations

from collections.abc import Callable, Collection, Mapping, Sequence
from dataclasses import dataclass, replace

from spatialgen.cost import CONVENTIONS, PAPER, Convention
from spatialgen.emit import base
from spatialgen.emit.base import (
    ARITHMETIC,
    EmitContext,
    Emitted,
    OpTable,
    Printer,
    Syntax,
    doc_lines,
    op_table,
    render_template,
    statements,
)
from spatialgen.emit.batch import (
    BATCH_SUFFIX,
    BLOCK,
    F32_SUFFIX,
    LANES,
    SCALAR_ONLY,
    SOA_SUFFIX,
    Conversion,
    Split,
    blocked,
    broadcast_splits,
    conversions,
    cost_phrase,
    f32_literal,
    fresh,
    port_names,
    route_cost,
    transposed,
)
from spatialgen.emit.body import Body, Store, scheduled, sequential
from spatialgen.emit.unit import Emission, Unit
from spatialgen.ir import Input, Kernel, Op, Operand
from spatialgen.layouts import Port

# libm's functions in double; the float forms call the same names suffixed f.
_LIBM = {
    Op.SQRT: "sqrt", Op.SIN: "sin", Op.COS: "cos", Op.ATAN2: "atan2", Op.MAX: "fmax",
    Op.MIN: "fmin", Op.ABS: "fabs", Op.COPYSIGN: "copysign",
}  # fmt: skip
_C_EXTRA: OpTable = {Op.SELECT: lambda c, a, b: f"{c} ? {a} : {b}"}
C_OPS: OpTable = {**op_table({**ARITHMETIC, Op.DIV: "/", Op.AND: "&&"}, _LIBM), **_C_EXTRA}
# The float forms: the same operators, libm's float functions, float literals.
C_OPS_F32: OpTable = {
    **op_table({**ARITHMETIC, Op.DIV: "/", Op.AND: "&&"}, {op: f + "f" for op, f in _LIBM.items()}),
    **_C_EXTRA,
}


# The transposed path's vector body (see _transposed): GCC's and Clang's vector
# arithmetic on AVX's types, the square root's intrinsic; nothing else is transposed.
# C's real type -> (its vector, its half vector, the intrinsics' suffix)
_VECTOR = {"double": ("__m256d", "__m128d", "pd"), "float": ("__m256", "__m128", "ps")}
_PRECISION = {"double": base.FLOAT64, "float": base.FLOAT32}


def _vector_printer(real: str) -> Printer:
    suffix = _VECTOR[real][2]
    ops = op_table({Op.ADD: "+", Op.SUB: "-", Op.MUL: "*", Op.DIV: "/"},
                   {Op.SQRT: f"_mm256_sqrt_{suffix}"})  # fmt: skip
    return Printer(ops, f32_literal) if real == "float" else Printer(ops)


def _syntax(real: str) -> Syntax:
    return Syntax(assign="const {kind} {lhs} = {rhs}", comment="//", end=";", real=real,
                  boolean="int", unread="(void){};")  # fmt: skip


def _escape_comment(line: str) -> str:
    """A comment line that cannot close the comment it stands in."""
    return line.replace("*/", "* /")


@dataclass(frozen=True)
class FunctionView:
    """One C function: its declaration in the header, its definition in the source."""

    name: str
    params: str  # with the restrict macro, as both files spell it
    doc: list[str]
    statements: list[str]
    # file-local functions the source defines before this one (a batch function's
    # broadcast loops); the header does not declare them
    helpers: tuple[FunctionView, ...] = ()
    # the preprocessor condition a file-local function is compiled under ("": always)
    guard: str = ""


def _params(k: Kernel, restrict: str, real: str = "double") -> str:
    return ", ".join(
        [f"const {real} *{restrict} {p.name}" for p in k.inputs]
        + [f"{real} *{restrict} {p.name}" for p in k.outputs]
    )


def _parallel(count: str, omp_min: str) -> list[str]:
    """The OpenMP pragma that splits the loop that follows across threads for a
    large batch (``count`` at least ``omp_min``); ignored without OpenMP."""
    return ["#ifdef _OPENMP",
            f"#pragma omp parallel for schedule(static) if ({count} >= {omp_min})",
            "#endif"]  # fmt: skip


def _independent(count: str, omp_min: str, vectorizes: bool) -> list[str]:
    """The pragmas before a loop whose iterations are independent (an SoA loop):
    split across threads with OpenMP, vectorized where the body ``vectorizes``. The
    loop writes each output's components through one pointer at distances the
    compiler cannot bound; without the pragma GCC checks each pair at run time, and
    gives up beyond 10 pairs (5 components): ht_compose's 9 would stay scalar. A
    loop that calls a function of :data:`~spatialgen.emit.batch.SCALAR_ONLY` asks for
    no vectorization: Clang warns where it cannot, an error under -Werror."""
    if not vectorizes:
        return _parallel(count, omp_min)
    return ["#ifdef _OPENMP",
            f"#pragma omp parallel for simd schedule(static) if ({count} >= {omp_min})",
            "#elif defined(__clang__)",
            "#pragma clang loop vectorize(assume_safety)",
            "#elif defined(__GNUC__)",
            "#pragma GCC ivdep",
            "#endif"]  # fmt: skip


class _ElementPrinter(Printer):
    """A printer of the scalar body for one element of arrays of components:
    component ``c`` of input ``X`` is read at ``address(X, c)``. A conjunction of
    two comparisons (each 0 or 1) is ``&``, the same value as ``&&`` without its
    branch, which would keep the loop from vectorizing (AVX2 has no mask to
    if-convert it with: qv_from_ht, qv_from_mat34)."""

    def __init__(self, printer: Printer, address: Callable[[str, int], str]) -> None:
        super().__init__({**printer.ops, Op.AND: base.infix("&")}, printer.literal)
        self.address = address

    def operand(self, a: Operand) -> str:
        return self.address(a.port, a.index) if isinstance(a, Input) else super().operand(a)


def _element_statements(
    k: Kernel, printer: Printer, real: str, address: Callable[[str, int], str]
) -> list[str]:
    """The scalar body's statements, in its order, with every input read and output
    written at ``address(port, component)``; no line for an unread input."""
    element = _ElementPrinter(printer, address)
    body = sequential(k)
    assigns = Body(body.name, k, tuple(x for x in body.lines if not isinstance(x, Store)))
    lines = statements(assigns, element, replace(_syntax(real), unread=""))
    return lines + [f"{address(x.port, x.index)} = {element.operand(x.value)};"
                    for x in body.lines if isinstance(x, Store)]  # fmt: skip


def _unread(k: Kernel) -> list[str]:
    return [f"(void){name};" for name in sequential(k).unread]


def _soa(k: Kernel, name: str, real: str, restrict: str, omp_min: str,
         printer: Printer) -> FunctionView:  # fmt: skip
    """``<name>_soa<suffix>(n, X, ...)``: the scalar body in a loop over ``n``
    elements stored component-major, component c of element i of X at
    ``X[c * n + i]``: the loop's loads and stores are unit-stride, so it vectorizes."""
    local = set(port_names(k))
    count = fresh("n", local)
    index = fresh("i", local | {count})

    def address(port: str, c: int) -> str:
        return f"{port}[{f'{c} * {count} + ' if c else ''}{index}]"

    sizes = ", ".join(f"{p.name} {p.layout.size}" for p in (*k.inputs, *k.outputs))
    doc = [
        f"{k.name} on {count} elements{' in float' if real == 'float' else ''}, stored as "
        f"structures of arrays: component c of element {index} of",
        f"operand X is X[c * {count} + {index}] (X holds {count} * its size values: {sizes}).",
        "Outputs must not overlap inputs or each other. Per element the scalar kernel's",
        "operations in its order, so its results bit for bit; "
        + ("the loop vectorizes." if blocked(k) else "the loop does not vectorize (see above)."),
    ]
    params = ", ".join([f"size_t {count}"]
                       + [f"const {real} *{restrict} {p.name}" for p in k.inputs]
                       + [f"{real} *{restrict} {p.name}" for p in k.outputs])  # fmt: skip
    vectorizes = not any(ins.op in SCALAR_ONLY for ins in k.body)
    body = [*_unread(k), *_independent(count, omp_min, vectorizes),
            f"for (size_t {index} = 0; {index} < {count}; ++{index}) {{",
            *(f"    {x}" for x in _element_statements(k, printer, real, address)),
            "}"]  # fmt: skip
    return FunctionView(name, params, doc, body)


def _blocks(parts: _BatchParts, name: str, block: int, printer: Printer, taken: set[str],
            ) -> tuple[FunctionView, list[str]]:  # fmt: skip
    """The file-local function that runs ``name`` on the whole blocks of ``block``
    elements of a batch, and the public function's call of it.

    In a loop over a block the scalar body reads each input where it is and
    writes each output into a local array of components, scattered after the
    loop. With no store to the operands inside, the loop vectorizes (a strided
    store may overlap the next element's: the loop over all elements does not);
    its loads are built lane by lane. Reading the inputs into local arrays first
    was slower (0.6-0.9x the plain loop for ht_apply and qv_apply, against
    1.0-1.3x): GCC copies them 2 values at a time, and the vector loop's 4-value
    loads cannot be forwarded from those stores."""
    k, real = parts.kernel, parts.real
    names = parts.names()
    helper = fresh(f"{name}_blocks", taken | names)
    taken.add(helper)
    blocks = fresh("blocks", names)
    b = fresh("b", names | {blocks})
    j = fresh("j", names | {blocks, b})
    by_port = {o.port.name: o for o in parts.operands}
    outs = [o for o in parts.operands if not o.const]

    def element(o: _Operand, c: int) -> str:
        return f"{o.base}[({b} * {block} + {j}) * {o.stride}{f' + {c}' if c else ''}]"

    def address(port: str, c: int) -> str:
        o = by_port[port]
        return element(o, c) if o.const else f"{port}[{c}][{j}]"

    over_block = f"for (ptrdiff_t {j} = 0; {j} < {block}; ++{j}) {{"
    body = [f"const ptrdiff_t {blocks} = {parts.count} / {block};",
            *_parallel(parts.count, parts.omp_min),
            f"for (ptrdiff_t {b} = 0; {b} < {blocks}; ++{b}) {{",
            *(f"    {real} {o.port.name}[{o.port.layout.size}][{block}];" for o in outs),
            f"    {over_block}",
            *(f"        {x}" for x in _element_statements(k, printer, real, address)),
            "    }",
            f"    {over_block}",
            *(f"        {element(o, c)} = {o.port.name}[{c}][{j}];"
              for o in outs for c in range(o.port.layout.size)),
            "    }",
            "}"]  # fmt: skip
    doc = [
        f"{name} on the first {parts.count} - {parts.count} % {block} elements, in blocks "
        f"of {block}: the scalar body in a loop over",
        "a block that vectorizes (the same operations per element, so the same results",
        "bit for bit), its outputs written to local arrays of components, then scattered.",
    ]
    view = FunctionView(helper, parts.params(), doc, body)
    # with the strides as literals (as the broadcast functions are called) it was
    # slower still: 0.4-0.9x the call with the strides as given
    args = ", ".join([parts.count] + [f"{o.base}, {o.stride}" for o in parts.operands])
    call = [f"{helper}({args});"]
    return view, call


def _transposed(parts: _BatchParts, name: str, guard: str, prefix: str, taken: set[str]
                 ) -> tuple[FunctionView, list[str]]:  # fmt: skip
    """The file-local function that runs ``name`` on whole groups of W elements of
    contiguous operands (W = :data:`~spatialgen.emit.batch.LANES`: one AVX vector),
    compiled under ``guard``, and the public function's branch to it.

    Each input is read W values at a time, element by element (a chunk of W
    components of one element), and each W x W tile of chunks is transposed in
    registers (``<prefix>transpose_pd``, ``_ps``: helpers of the batch file), so
    that one vector holds one component of W elements; the scalar body then runs on
    those vectors, instruction by instruction; the outputs are transposed back and
    stored. A chunk that would reach past the group's last value is read under a
    mask and written in parts (``<prefix>store_pd``, ``_ps``); one that reaches
    into the next element is written before that element's own values, which
    overwrite it. (GCC builds the blocked loop's vectors one inserted value at a
    time; a transpose takes 2 shuffles per vector of 4 doubles, 3 per vector of 8
    floats.)"""
    k, real = parts.kernel, parts.real
    vector, half_vector, suffix = _VECTOR[real]
    transpose = f"{prefix}transpose_{suffix}"
    width = LANES[_PRECISION[real]]
    half = width // 2
    names = parts.names()
    helper = fresh(f"{name}_transposed", taken | names)
    taken.add(helper)
    i = parts.index
    tiles = {o.port.name: fresh(f"{o.port.name}_tile", names) for o in parts.operands}
    names |= set(tiles.values())

    def chunks(size: int) -> list[tuple[int, int]]:
        """(first component, span) of each chunk: whole vectors, then the last
        components in a half-width chunk where they fit in one."""
        whole, rest = divmod(size, width)
        spans = [width] * whole + ([half if rest <= half else width] if rest else [])
        return [(width * c, span) for c, span in enumerate(spans)]

    def mask(lanes: int, span: int) -> str:
        if real == "double" and span == half:  # a partial half chunk: its one lane
            return "_mm_set_epi64x(0, -1)"  # (high, low)
        bits = ", ".join("-1" if x < lanes else "0" for x in range(span))
        wide = "_mm256_setr_epi64x" if real == "double" else "_mm256_setr_epi32"
        return f"{wide if span == width else '_mm_setr_epi32'}({bits})"

    def reach(size: int, j: int, first: int, span: int) -> int:
        """How many of the span values at component ``first`` of element j lie in the group."""
        return min(span, width * size - (j * size + first))

    def tile(port: str, c: int) -> str:
        return f"{tiles[port]}[{c}]"

    def at(o: _Operand, j: int, first: int) -> str:
        return f"{o.base} + ({i} + {j}) * {o.port.layout.size}{f' + {first}' if first else ''}"

    body = [f"for (ptrdiff_t {i} = 0; {i} < {parts.count}; {i} += {width}) {{"]
    for o in parts.operands:
        first, span = chunks(o.port.layout.size)[-1]
        body.append(f"    {vector} {tiles[o.port.name]}[{first + span}];")
    for o in (x for x in parts.operands if x.const):
        size, array = o.port.layout.size, tiles[o.port.name]
        for first, span in chunks(size):
            wide = span == width
            loads = []
            for j in range(width):
                lanes, kind = reach(size, j, first, span), "_mm256" if wide else "_mm"
                loads.append(f"{kind}_loadu_{suffix}({at(o, j, first)})" if lanes == span
                             else f"{kind}_maskload_{suffix}({at(o, j, first)}, "
                                  f"{mask(lanes, span)})")  # fmt: skip
            if wide:
                body += [f"    {array}[{first + j}] = {x};" for j, x in enumerate(loads)]
                body.append(f"    {transpose}({array} + {first});")
            else:
                body.append(f"    {prefix}gather_half_{suffix}({array} + {first},")
                ends = [","] * (width - 1) + [");"]
                body += [f"        {x}{end}" for x, end in zip(loads, ends, strict=True)]
    body += [f"    {x}" for x in _element_statements(k, _vector_printer(real), vector, tile)]
    for o in (x for x in parts.operands if not x.const):
        size, array = o.port.layout.size, tiles[o.port.name]
        first, span = chunks(size)[-1]
        for c in range(size, first + span):  # lanes past the last component
            body.append(f"    {array}[{c}] = _mm256_setzero_{suffix}();")
        rows = fresh(f"{o.port.name}_rows", names)
        for first, span in chunks(size):
            if span == width:
                body.append(f"    {transpose}({array} + {first});")
            else:
                body += [f"    {half_vector} {rows}[{width}];",
                         f"    {prefix}scatter_half_{suffix}({array} + {first}, {rows});"]
        for j in range(width):  # element by element: a chunk's overreach is overwritten
            for first, span in chunks(size):
                lanes = reach(size, j, first, span)
                value = f"{array}[{first + j}]" if span == width else f"{rows}[{j}]"
                store = {(True, True): f"_mm256_storeu_{suffix}({at(o, j, first)}, {value})",
                         (False, True): f"_mm_storeu_{suffix}({at(o, j, first)}, {value})",
                         (True, False): f"{prefix}store_{suffix}({at(o, j, first)}, {value}, "
                                        f"{lanes})",
                         (False, False): f"{prefix}store_half_{suffix}({at(o, j, first)}, "
                                         f"{value}, {lanes})"}  # fmt: skip
                body.append(f"    {store[span == width, lanes == span]};")
    body.append("}")
    body = [*_parallel(parts.count, parts.omp_min), *body]
    doc = [
        f"{name} on {parts.count} elements (a multiple of {width}) of contiguous operands, "
        f"{width} at a time, transposed",
        f"in registers: one {vector} holds one component of {width} elements, and the scalar "
        "body runs on them",
        "instruction by instruction (the same operations per element: the same results bit "
        "for bit).",
    ]
    params = ", ".join([f"ptrdiff_t {parts.count}"] + [
        f"{o.const}{real} *{parts.restrict} {o.base}" for o in parts.operands])  # fmt: skip
    view = FunctionView(helper, params, doc, body, guard=guard)
    contiguous = " && ".join(f"{o.stride} == {o.port.layout.size}" for o in parts.operands)
    whole = fresh("whole", names)
    branch = [f"#if {guard}",
              f"if ({contiguous} && {parts.count} >= {width}) {{",
              f"    const ptrdiff_t {whole} = {parts.count} - {parts.count} % {width};",
              f"    {helper}({', '.join([whole] + [o.base for o in parts.operands])});",
              f"    {parts.count} -= {whole};",
              *(f"    {o.base} += {whole} * {o.port.layout.size};" for o in parts.operands),
              "}",
              "#endif"]  # fmt: skip
    return view, branch


@dataclass(frozen=True)
class _Operand:
    """One pointer argument of a batch function: its port and how the C names it."""

    port: Port
    const: str  # "const " for an input
    base: str
    stride: str


@dataclass(frozen=True)
class _BatchParts:
    """What the batch functions of one kernel and precision print with."""

    kernel: Kernel
    real: str
    restrict: str
    omp_min: str
    count: str
    index: str
    operands: tuple[_Operand, ...]

    def loop(self, body: list[str], broadcast: Collection[str] = (), start: str = "0") -> list[str]:
        """The loop over the elements from ``start`` on, each operand not in
        ``broadcast`` rebound to its own; split across threads when it starts at 0
        (else it is the tail of a blocked batch, fewer elements than a block)."""
        c, i = self.count, self.index
        lines = _parallel(c, self.omp_min) if start == "0" else []
        lines.append(f"for (ptrdiff_t {i} = {start}; {i} < {c}; ++{i}) {{")
        lines += [f"    {o.const}{self.real} *const {o.port.name} = {o.base} + {i} * {o.stride};"
                  for o in self.operands if o.port.name not in broadcast]  # fmt: skip
        return [*lines, *(f"    {s}" for s in body), "}"]

    def names(self) -> set[str]:
        """Every name the batch function's parameters and loop take (the ports too)."""
        return {self.count, self.index, *port_names(self.kernel)} | {
            name for o in self.operands for name in (o.base, o.stride)}  # fmt: skip

    def params(self, broadcast: str = "") -> str:
        """The parameters: n, then each operand's base and stride (none for ``broadcast``)."""
        return ", ".join([f"ptrdiff_t {self.count}"] + [
            f"{o.const}{self.real} *{self.restrict} {o.base}"
            + ("" if o.port.name == broadcast else f", ptrdiff_t {o.stride}")
            for o in self.operands
        ])  # fmt: skip

    def call(self, helper: str, broadcast: str, contiguous: bool) -> str:
        """A call of the broadcast function ``helper``, the other strides as given or
        (``contiguous``) as the literal operand sizes they were tested equal to."""
        args = [self.count] + [
            o.base if o.port.name == broadcast
            else f"{o.base}, {o.port.layout.size if contiguous else o.stride}"
            for o in self.operands
        ]  # fmt: skip
        return f"{helper}({', '.join(args)});"


def _parts(k: Kernel, real: str, restrict: str, omp_min: str) -> _BatchParts:
    local = set(port_names(k))
    count = fresh("n", local)
    index = fresh("i", local | {count})
    local |= {count, index}
    operands = []
    for p, const in [*((p, "const ") for p in k.inputs), *((p, "") for p in k.outputs)]:
        base = fresh(f"{p.name}_base", local)
        stride = fresh(f"{p.name}_stride", local | {base})
        local |= {base, stride}
        operands.append(_Operand(p, const, base, stride))
    return _BatchParts(k, real, restrict, omp_min, count, index, tuple(operands))


def _broadcast(
    parts: _BatchParts, s: Split, name: str, printer: Printer, conventions: Sequence[Convention],
    taken: set[str],
) -> tuple[FunctionView, list[str], str]:  # fmt: skip
    """The file-local function that runs ``name`` with one input broadcast, the
    public function's branch to it, and the line of its doc that states its counts."""
    (port,) = s.broadcast
    b = next(o for o in parts.operands if o.port.name == port)
    helper = fresh(f"{name}_{port}_once", taken | parts.names())
    taken.add(helper)
    costs = "; ".join(cost_phrase(s, c)
                      + ("" if c is PAPER else f" ({c.name} convention)")
                      for c in conventions)  # fmt: skip
    what = f"{b.stride} == 0 ({port} broadcast): {costs}."
    syntax = _syntax(parts.real)
    once, each = s.bodies()
    body = [f"const {parts.real} *const {port} = {b.base};"]
    body += statements(once, printer, replace(syntax, unread=""))
    body += parts.loop(statements(each, printer, syntax), s.broadcast)
    doc = [f"{name} with {what}",
           f"{len(s.once)} statements of the scalar body run once, the other {len(s.each)} "
           "and the stores per element.",
           "Called with contiguous operands' strides as literals, so that the compiler",
           "specializes it for them (inlined or cloned) and can vectorize the loop."]  # fmt: skip
    view = FunctionView(helper, parts.params(port), doc, body)
    # a batch of no elements reads no input, as the general loop does
    contiguous = " && ".join(f"{o.stride} == {o.port.layout.size}" for o in parts.operands
                             if o.port.name != port)  # fmt: skip
    dispatch = [f"if ({b.stride} == 0 && {parts.count} > 0) {{",
                f"    if ({contiguous}) {{",
                f"        {parts.call(helper, port, contiguous=True)}",
                "    } else {",
                f"        {parts.call(helper, port, contiguous=False)}",
                "    }",
                "    return;",
                "}"]  # fmt: skip
    return view, dispatch, what


def _converted(parts: _BatchParts, conversion: Conversion, kernels: Mapping[str, Kernel],
               symbol: Callable[[str], str]) -> tuple[list[str], str]:  # fmt: skip
    """The branch that, with the input broadcast and enough elements, converts it once
    and calls the route's batch function with the converted value broadcast (``symbol``
    names a kernel's batch function of this precision); and the line of the doc."""
    route, port = conversion.route, conversion.port
    b = next(o for o in parts.operands if o.port.name == port)
    taken = parts.names()
    branch = [f"if ({b.stride} == 0 && {parts.count} >= {conversion.from_n}) {{"]
    value = b.base
    for j, name in enumerate(route.convert):
        c = kernels[name]
        into = fresh(f"{port}_converted{j}", taken)
        taken.add(into)
        size_in, size_out = c.inputs[0].layout.size, c.outputs[0].layout.size
        branch += [f"    {parts.real} {into}[{size_out}];",
                   f"    {symbol(name)}(1, {value}, {size_in}, {into}, {size_out});"]  # fmt: skip
        value = into
    by_name = {o.port.name: o for o in parts.operands}
    target = kernels[route.kernel]
    args = [parts.count] + [
        f"{value}, 0" if p.name == route.port
        else f"{by_name[p.name].base}, {by_name[p.name].stride}"
        for p in (*target.inputs, *target.outputs)
    ]  # fmt: skip
    branch += [f"    {symbol(route.kernel)}({', '.join(args)});", "    return;", "}"]
    cost = route_cost(route, kernels)
    steps = ", then ".join(f"{c}_batch" for c in route.convert)
    what = (f"{b.stride} == 0 and {parts.count} >= {conversion.from_n}: {port} converted "
            f"once ({steps}), then {route.kernel}_batch with it broadcast: "
            f"{cost.once.summary()} once; {cost.each.summary()} per element (fewer operations "
            f"than below from {conversion.from_n} elements on); the results agree with the "
            "loops below to rounding, not bit for bit.")  # fmt: skip
    return branch, what


def _batch(
    k: Kernel, name: str, real: str, restrict: str, omp_min: str, printer: Printer,
    body: list[str], taken: set[str], convention: str, transpose: tuple[str, str],
    converted: tuple[Conversion, Mapping[str, Kernel], Callable[[str], str]] | None = None,
) -> FunctionView:  # fmt: skip
    """``<name>_batch<suffix>(n, X, X_stride, ...)``: the scalar body in a loop whose
    index rebinds each port name to its element.

    Before that loop, one branch per specialized input (all of them, up to four:
    see :func:`~spatialgen.emit.batch.broadcast_splits`): when its stride is 0, a
    file-local function of the same arguments (less that stride) computes what
    depends on it alone once, then loops over the rest of the body. ``body``: the
    scalar kernel's statements; ``taken``: the names the file defines, to which the
    new functions' names are added; ``transpose``: the transposed path's guard macro
    and the prefix of its helpers (see :func:`_transposed`)."""
    parts = _parts(k, real, restrict, omp_min)
    sizes = ", ".join(f"{p.name} {p.layout.size}" for p in (*k.inputs, *k.outputs))
    doc = [
        f"{k.name} on {parts.count} elements{' in float' if real == 'float' else ''}: element "
        f"{parts.index} of operand X is X_base + {parts.index} * X_stride,",
        f"a stride counting {real} values (at least the operand's size: {sizes}; 0 broadcasts "
        "an input).",
        "Outputs must not overlap inputs or each other. Cost per element: as the scalar kernel;",
        "with an input broadcast, what depends on it alone is computed once:",
    ]
    conventions = [PAPER] if convention == PAPER.name else [PAPER, CONVENTIONS[convention]]
    helpers: list[FunctionView] = []
    dispatch: list[str] = []
    if converted is not None:  # converting the broadcast input first pays from some n on
        dispatch, what = _converted(parts, *converted)
        doc.append(what)
    for s in broadcast_splits(k):
        view, branch, what = _broadcast(parts, s, name, printer, conventions, taken)
        helpers.append(view)
        dispatch += branch
        doc.append(what)
    if transposed(k):  # contiguous operands: whole groups transposed in registers first
        view, branch = _transposed(parts, name, *transpose, taken)
        helpers.append(view)
        dispatch += branch
        width = LANES[_PRECISION[real]]
        doc.append(f"With contiguous operands (each stride its operand's size) and AVX, whole "
                   f"groups of {width} elements")
        doc.append("are transposed in registers first (see the header), then the rest as "
                   "below.")
    if blocked(k):  # the whole blocks, then the rest element by element
        block = BLOCK[_PRECISION[real]]
        view, call = _blocks(parts, name, block, printer, taken)
        helpers.append(view)
        c = parts.count
        general = [*call, *parts.loop(body, start=f"{c} - {c} % {block}")]
        doc.append(f"Without a broadcast, blocks of {block} elements run in a loop that "
                   "vectorizes across elements,")  # fmt: skip
        doc.append(f"the last {c} % {block} elements one by one (the same results bit for bit).")
    else:  # nothing that vectorizes (see blocked): blocks would only add copies
        general = parts.loop(body)
    # the scalar kernel's statements are printed once, in the loop over the elements
    return FunctionView(name, parts.params(), doc, dispatch + general, tuple(helpers))


@dataclass(frozen=True)
class CTarget:
    name: str = "c"
    template_dir: str = "c"

    def render(self, units: Sequence[Unit], ctx: EmitContext) -> Emission:
        """The target's files and every function they define."""
        printer, printer32 = Printer(C_OPS), Printer(C_OPS_F32, literal=f32_literal)
        macro = ctx.package.upper()
        restrict, omp_min = f"{macro}_RESTRICT", f"{macro}_OMP_MIN_N"
        transpose = (f"{macro}_TRANSPOSE", ctx.c_symbol(""))
        stems = {form: f"{ctx.package}{tail}" for form, tail in
                 (("scalar", ""), ("batch", "_batch"), ("scheduled", "_scheduled"))}  # fmt: skip
        functions: dict[str, list[FunctionView]] = {form: [] for form in stems}
        entries = []
        # the batch file's exported names, which its file-local functions must not take
        taken = {ctx.c_symbol(u.name) + tail for u in units
                 for tail in (F32_SUFFIX, BATCH_SUFFIX, BATCH_SUFFIX + F32_SUFFIX, SOA_SUFFIX,
                              SOA_SUFFIX + F32_SUFFIX)}  # fmt: skip

        # a broadcast input converted first where that pays (a QV applied to many points)
        kernels64 = {u.name: u.costed.kernel for u in units}
        kernels32 = {u.name: u.float32 for u in units}
        routes = conversions(kernels64)

        def batch_of(suffix: str) -> Callable[[str], str]:
            return lambda kernel: ctx.c_symbol(kernel) + BATCH_SUFFIX + suffix

        def add(form: str, unit: Unit, view: FunctionView, precision: str, kind: str = "",
                procs: int | None = None) -> None:  # fmt: skip
            functions[form].append(view)
            entries.append(Emitted(unit.name, self.name, kind or form, precision, view.name,
                                   f"c/{stems[form]}.c", procs))  # fmt: skip

        for u in units:
            ck = u.costed
            k, doc = ck.kernel, [_escape_comment(x) for x in doc_lines(ck, ctx)]
            body64 = statements(sequential(k), printer, _syntax("double"))
            body32 = statements(sequential(u.float32), printer32, _syntax("float"))
            name = ctx.c_symbol(k.name)
            add("scalar", u, FunctionView(name, _params(k, restrict), doc, body64), base.FLOAT64)
            f32 = f"{name} in float: the same operations, float literals and float functions."
            add("batch", u, FunctionView(name + F32_SUFFIX, _params(k, restrict, "float"),
                                         [f32], body32), base.FLOAT32, "scalar")  # fmt: skip
            batch = name + BATCH_SUFFIX
            route = routes.get(k.name)
            via64 = None if route is None else (route, kernels64, batch_of(""))
            via32 = None if route is None else (route, kernels32, batch_of(F32_SUFFIX))
            add("batch", u, _batch(k, batch, "double", restrict, omp_min, printer, body64,
                                   taken, ctx.convention, transpose, via64),
                base.FLOAT64)  # fmt: skip
            add("batch", u, _batch(u.float32, batch + F32_SUFFIX, "float", restrict, omp_min,
                                   printer32, body32, taken, ctx.convention, transpose, via32),
                base.FLOAT32)  # fmt: skip
            soa = name + SOA_SUFFIX
            add("batch", u, _soa(k, soa, "double", restrict, omp_min, printer), base.FLOAT64,
                "soa")  # fmt: skip
            add("batch", u, _soa(u.float32, soa + F32_SUFFIX, "float", restrict, omp_min,
                                 printer32), base.FLOAT32, "soa")  # fmt: skip
            for s in u.schedules:
                body = scheduled(k, s)
                head = [
                    f"{k.name} as scheduled on {s.P} processors, {s.cycles} cycles "
                    f"({s.profile.name} latencies; Funda & Paul 1988, Sec. 4.3).",
                    "",
                ]
                view = FunctionView(ctx.c_symbol(body.name), _params(k, restrict), head + doc,
                                    statements(body, printer, _syntax("double")))  # fmt: skip
                add("scheduled", u, view, base.FLOAT64, procs=s.P)
        files = {}
        for form, stem in stems.items():
            layout: dict[str, object] = {
                "package": ctx.package, "stem": stem, "restrict": restrict,
                "block64": BLOCK[base.FLOAT64], "block32": BLOCK[base.FLOAT32],
                "transpose": transpose[0], "lanes64": LANES[base.FLOAT64],
                "lanes32": LANES[base.FLOAT32],
                "scalar_only": ", ".join(sorted(_LIBM[op] for op in SCALAR_ONLY)),
                "guard": f"{stem.upper()}_H", "omp_min": omp_min, "kernels": functions[form],
                "prefix": ctx.c_symbol(""),
            }  # fmt: skip
            header = "kernels" if form == "scalar" else form
            source = "batch" if form == "batch" else "source"
            for ext, template in (("h", f"{header}.h.jinja"), ("c", f"{source}.c.jinja")):
                files[f"c/{stem}.{ext}"] = render_template(
                    self.template_dir, template, "//", "", **layout
                )
        return Emission(files, entries)
