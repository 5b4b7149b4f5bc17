"""The C99 target: ``c/<package>.h`` and ``c/<package>.c``, libm only.

Inputs are ``const double *restrict``, outputs ``double *restrict`` (so an
output must not alias an input), no allocation, one ``const`` local per
instruction. The header is usable from C++ (``extern "C"``).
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
    print_scale,
    render_template,
)
from spatialgen.ir import Input, Kernel, Op

C_OPS: OpTable = {
    Op.ADD: lambda a, b: f"{a} + {b}",
    Op.SUB: lambda a, b: f"{a} - {b}",
    Op.MUL: lambda a, b: f"{a} * {b}",
    Op.DIV: lambda a, b: f"{a} / {b}",
    Op.SCALE: print_scale,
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


@dataclass(frozen=True)
class CTarget:
    name: str = "c"
    template_dir: str = "c"

    def render(self, kernels: Sequence[CostedKernel], ctx: EmitContext) -> dict[str, str]:
        printer = Printer(C_OPS)
        restrict = f"{ctx.package.upper()}_RESTRICT"
        views, header_views = [], []
        for ck in kernels:
            k = ck.kernel
            lines, stores = kernel_lines(k, printer)
            read = {a.port for ins in k.body for a in ins.args if isinstance(a, Input)}
            read |= {a.port for _, _, a in k.results if isinstance(a, Input)}
            # an input the kernel never reads would trip -Wunused-parameter
            statements = [f"(void){p.name};" for p in k.inputs if p.name not in read]
            statements += [
                f"const {'int' if cond else 'double'} {lhs} = {rhs};" for lhs, rhs, cond in lines
            ]
            statements += [f"{lhs} = {rhs};" for lhs, rhs in stores]
            doc = doc_lines(ck, ctx)
            views.append(KernelView(k.name, _params(k, "restrict"), doc, statements))
            header_views.append(KernelView(k.name, _params(k, restrict), doc, []))
        view = {"package": ctx.package, "guard": f"{ctx.package.upper()}_H", "restrict": restrict}
        return {
            f"c/{ctx.package}.h": render_template(
                self.template_dir, "kernels.h.jinja", "//", kernels=header_views, **view
            ),
            f"c/{ctx.package}.c": render_template(
                self.template_dir, "kernels.c.jinja", "//", kernels=views, **view
            ),
        }


def _params(k: Kernel, restrict: str) -> str:
    return ", ".join(
        [f"const double *{restrict} {p.name}" for p in k.inputs]
        + [f"double *{restrict} {p.name}" for p in k.outputs]
    )
