"""The C99 target, libm only, usable from C++:

    c/<package>.h, .c                     the scalar kernels, in double
    c/<package>_batch.h, .c               k_f32 (float), k_batch and k_batch_f32: the scalar
                                          body looped over n elements, each operand with its
                                          own element stride (0 broadcasts it), in a loop the
                                          compiler can vectorize and OpenMP can split
    c/<package>_scheduled.h, .c           k_p<P>: the kernel in the order of a schedule

Every exported name carries the build's C prefix (``ctx.c_symbol``; by default the
package's name: ``spatialkernels_qv_apply``), so the kernels link beside other code.

Inputs are ``const double *<PKG>_RESTRICT``, outputs ``double *<PKG>_RESTRICT`` (so an
output must not alias an input; the header's macro spells ``restrict`` in C and
``__restrict`` in C++), no allocation, one ``const`` local per instruction.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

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
from spatialgen.emit.batch import BATCH_SUFFIX, F32_SUFFIX, f32_literal, fresh, port_names
from spatialgen.emit.body import scheduled, sequential
from spatialgen.emit.unit import Emission, Unit
from spatialgen.ir import Kernel, Op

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


def _params(k: Kernel, restrict: str, real: str = "double") -> str:
    return ", ".join(
        [f"const {real} *{restrict} {p.name}" for p in k.inputs]
        + [f"{real} *{restrict} {p.name}" for p in k.outputs]
    )


def _batch(
    k: Kernel, name: str, real: str, restrict: str, omp_min: str, body: list[str]
) -> FunctionView:
    """``<name>_batch<suffix>(n, X, X_stride, ...)``: the scalar body in a loop whose
    index rebinds each port name to its element."""
    taken = set(port_names(k))
    count = fresh("n", taken)
    index = fresh("i", taken | {count})
    taken |= {count, index}
    params = [f"ptrdiff_t {count}"]
    loop = [
        "#ifdef _OPENMP",
        f"#pragma omp parallel for schedule(static) if ({count} >= {omp_min})",
        "#endif",
        f"for (ptrdiff_t {index} = 0; {index} < {count}; ++{index}) {{",
    ]
    for p, const in [*((p, "const ") for p in k.inputs), *((p, "") for p in k.outputs)]:
        base = fresh(f"{p.name}_base", taken)
        stride = fresh(f"{p.name}_stride", taken | {base})
        taken |= {base, stride}
        params.append(f"{const}{real} *{restrict} {base}, ptrdiff_t {stride}")
        loop.append(f"    {const}{real} *const {p.name} = {base} + {index} * {stride};")
    sizes = ", ".join(f"{p.name} {p.layout.size}" for p in (*k.inputs, *k.outputs))
    doc = [
        f"{k.name} on {count} elements{' in float' if real == 'float' else ''}: element "
        f"{index} of operand X is X_base + {index} * X_stride,",
        f"a stride counting {real} values (at least the operand's size: {sizes}; 0 broadcasts "
        "an input).",
        "Outputs must not overlap inputs or each other. Cost per element: as the scalar kernel.",
    ]
    return FunctionView(name, ", ".join(params), doc, [*loop, *(f"    {s}" for s in body), "}"])


@dataclass(frozen=True)
class CTarget:
    name: str = "c"
    template_dir: str = "c"

    def render(self, units: Sequence[Unit], ctx: EmitContext) -> Emission:
        """The target's files and every function they define."""
        printer, printer32 = Printer(C_OPS), Printer(C_OPS_F32, literal=f32_literal)
        macro = ctx.package.upper()
        restrict, omp_min = f"{macro}_RESTRICT", f"{macro}_OMP_MIN_N"
        stems = {form: f"{ctx.package}{tail}" for form, tail in
                 (("scalar", ""), ("batch", "_batch"), ("scheduled", "_scheduled"))}  # fmt: skip
        functions: dict[str, list[FunctionView]] = {form: [] for form in stems}
        entries = []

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
            add("batch", u, _batch(k, batch, "double", restrict, omp_min, body64), base.FLOAT64)
            add("batch", u, _batch(k, batch + F32_SUFFIX, "float", restrict, omp_min, body32),
                base.FLOAT32)  # fmt: skip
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
