"""The C99 target: ``c/<package>.h`` and ``c/<package>.c``, libm only, and the
float and batched forms in ``c/<package>_batch.h`` and ``c/<package>_batch.c``.

Inputs are ``const double *restrict``, outputs ``double *restrict`` (so an
output must not alias an input), no allocation, one ``const`` local per
instruction. The header is usable from C++ (``extern "C"``).

Besides each scalar kernel ``k``, the ``_batch`` files hold its batched and float32 forms
(see :mod:`spatialgen.emit.batch`): ``k_batch`` loops the same body over ``n``
elements, each operand with its own element stride (0 broadcasts it), in a
loop that the compiler can vectorize and that OpenMP parallelizes when the file
is compiled with it (``-fopenmp``); ``k_f32`` and ``k_batch_f32`` are the same
in ``float``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from spatialgen.emit.base import (
    CostedKernel,
    EmitContext,
    KernelView,
    OpTable,
    Printer,
    doc_lines,
    kernel_lines,
    render_template,
)
from spatialgen.emit.batch import BATCH_SUFFIX, F32_SUFFIX, f32_literal, fresh, port_names
from spatialgen.ir import Input, Kernel, Op

C_OPS: OpTable = {
    Op.ADD: lambda a, b: f"{a} + {b}",
    Op.SUB: lambda a, b: f"{a} - {b}",
    Op.MUL: lambda a, b: f"{a} * {b}",
    Op.DIV: lambda a, b: f"{a} / {b}",
    Op.SQRT: lambda a: f"sqrt({a})",
    Op.SIN: lambda a: f"sin({a})",
    Op.COS: lambda a: f"cos({a})",
    Op.ATAN2: lambda a, b: f"atan2({a}, {b})",
    Op.GT: lambda a, b: f"{a} > {b}",
    Op.GE: lambda a, b: f"{a} >= {b}",
    Op.AND: lambda a, b: f"{a} && {b}",
    Op.SELECT: lambda c, a, b: f"{c} ? {a} : {b}",
    Op.MAX: lambda a, b: f"fmax({a}, {b})",
    Op.MIN: lambda a, b: f"fmin({a}, {b})",
    Op.ABS: lambda a: f"fabs({a})",
    Op.COPYSIGN: lambda a, b: f"copysign({a}, {b})",
}


# The float forms: the same operators, libm's float functions, float literals.
C_OPS_F32: OpTable = {
    **C_OPS,
    Op.SQRT: lambda a: f"sqrtf({a})",
    Op.SIN: lambda a: f"sinf({a})",
    Op.COS: lambda a: f"cosf({a})",
    Op.ATAN2: lambda a, b: f"atan2f({a}, {b})",
    Op.MAX: lambda a, b: f"fmaxf({a}, {b})",
    Op.MIN: lambda a, b: f"fminf({a}, {b})",
    Op.ABS: lambda a: f"fabsf({a})",
    Op.COPYSIGN: lambda a, b: f"copysignf({a}, {b})",
}


@dataclass(frozen=True)
class BatchView:
    """A batched kernel as the C template lays it out: the loop over ``count``
    with index ``index``, one pointer per operand bound per element
    (``bindings``), then the scalar body (``statements``)."""

    name: str
    params: str
    doc: list[str]
    count: str
    index: str
    bindings: list[str]
    statements: list[str]


def _body(k: Kernel, printer: Printer, real: str) -> list[str]:
    """The scalar body as C statements, in the value type ``real``."""
    lines, stores = kernel_lines(k, printer)
    read = {a.port for ins in k.body for a in ins.args if isinstance(a, Input)}
    read |= {a.port for _, _, a in k.results if isinstance(a, Input)}
    # an input the kernel never reads would trip -Wunused-parameter
    statements = [f"(void){p.name};" for p in k.inputs if p.name not in read]
    statements += [f"const {'int' if cond else real} {lhs} = {rhs};" for lhs, rhs, cond in lines]
    statements += [f"{lhs} = {rhs};" for lhs, rhs in stores]
    return statements


@dataclass(frozen=True)
class CTarget:
    name: str = "c"
    template_dir: str = "c"

    def render(self, kernels: Sequence[CostedKernel], ctx: EmitContext) -> dict[str, str]:
        printer, printer32 = Printer(C_OPS), Printer(C_OPS_F32, literal=f32_literal)
        restrict = f"{ctx.package.upper()}_RESTRICT"
        views, header_views = [], []
        f32_views, f32_header_views = [], []
        batch_views, batch_header_views = [], []
        for ck in kernels:
            k = ck.kernel
            doc = doc_lines(ck, ctx)
            statements = _body(k, printer, "double")
            views.append(KernelView(k.name, _params(k, "restrict"), doc, statements))
            header_views.append(KernelView(k.name, _params(k, restrict), doc, []))
            name32 = k.name + F32_SUFFIX
            body32 = _body(k, printer32, "float")
            f32_views.append(KernelView(name32, _params(k, "restrict", "float"), [], body32))
            f32_header_views.append(
                KernelView(name32, _params(k, restrict, "float"), _f32_doc(k), [])
            )
            for real, suffix, body in (("double", "", statements), ("float", F32_SUFFIX, body32)):
                batch_views.append(_batch_view(k, real, suffix, "restrict", body))
                batch_header_views.append(_batch_view(k, real, suffix, restrict, []))
        view = {"package": ctx.package, "guard": f"{ctx.package.upper()}_H", "restrict": restrict}
        batch_view = {
            **view,
            "guard": f"{ctx.package.upper()}_BATCH_H",
            "omp_min": f"{ctx.package.upper()}_OMP_MIN_N",
        }
        return {
            f"c/{ctx.package}.h": render_template(
                self.template_dir, "kernels.h.jinja", "//", kernels=header_views, **view
            ),
            f"c/{ctx.package}.c": render_template(
                self.template_dir, "kernels.c.jinja", "//", kernels=views, **view
            ),
            f"c/{ctx.package}_batch.h": render_template(
                self.template_dir, "batch.h.jinja", "//", f32_kernels=f32_header_views,
                batches=batch_header_views, **batch_view,
            ),  # fmt: skip
            f"c/{ctx.package}_batch.c": render_template(
                self.template_dir, "batch.c.jinja", "//", f32_kernels=f32_views,
                batches=batch_views, **batch_view,
            ),  # fmt: skip
        }


def _params(k: Kernel, restrict: str, real: str = "double") -> str:
    return ", ".join(
        [f"const {real} *{restrict} {p.name}" for p in k.inputs]
        + [f"{real} *{restrict} {p.name}" for p in k.outputs]
    )


def _f32_doc(k: Kernel) -> list[str]:
    return [f"{k.name} in float: the same operations, float literals and libm's float functions."]


def _batch_view(k: Kernel, real: str, suffix: str, restrict: str, body: list[str]) -> BatchView:
    """``<name>_batch<suffix>(n, X_base, X_stride, ...)``: the header names the
    pointers after the ports; the definition rebinds the port names per element."""
    taken = set(port_names(k)) | {f"t{i}" for i in range(len(k.body))}
    count = fresh("n", taken)
    taken.add(count)
    index = fresh("i", taken)
    taken.add(index)
    params = [f"ptrdiff_t {count}"]
    bindings = []
    header = not body
    for p, const in [*((p, "const ") for p in k.inputs), *((p, "") for p in k.outputs)]:
        base = p.name if header else fresh(f"{p.name}_base", taken)
        taken.add(base)
        stride = fresh(f"{p.name}_stride", taken)
        taken.add(stride)
        params.append(f"{const}{real} *{restrict} {base}, ptrdiff_t {stride}")
        bindings.append(f"{const}{real} *const {p.name} = {base} + {index} * {stride};")
    name = k.name + BATCH_SUFFIX + suffix
    sizes = ", ".join(f"{p.name} {p.layout.size}" for p in (*k.inputs, *k.outputs))
    doc = [
        f"{k.name} on {count} elements{' in float' if real == 'float' else ''}: element "
        f"{index} of operand X is X + {index} * X_stride,",
        f"a stride counting {real} values (at least the operand's size: {sizes}; 0 broadcasts "
        "an input).",
        "Outputs must not overlap inputs or each other. Cost per element: as the scalar kernel.",
    ]
    return BatchView(name, ", ".join(params), doc, count, index, bindings, body)
