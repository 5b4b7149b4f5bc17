"""The Python targets: pure Python (``math`` only) and Numba (``@njit``).

Both print the same lines; they differ in the module header and decorator, and
in how a division by zero and the square root of a negative number behave:
Numba with ``error_model="numpy"`` follows IEEE 754 (NaN, inf) like C, and the
pure-Python kernels call two small helpers that do the same instead of raising.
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
from spatialgen.ir import Op


def _ops(ieee_helpers: bool) -> OpTable:
    return {
        Op.ADD: lambda a, b: f"{a} + {b}",
        Op.SUB: lambda a, b: f"{a} - {b}",
        Op.MUL: lambda a, b: f"{a} * {b}",
        Op.DIV: (lambda a, b: f"_div({a}, {b})") if ieee_helpers else (lambda a, b: f"{a} / {b}"),
        Op.SCALE: print_scale,
        Op.SQRT: (lambda a: f"_sqrt({a})") if ieee_helpers else (lambda a: f"math.sqrt({a})"),
        Op.SIN: lambda a: f"math.sin({a})",
        Op.COS: lambda a: f"math.cos({a})",
        Op.ATAN2: lambda a, b: f"math.atan2({a}, {b})",
        Op.GT: lambda a, b: f"{a} > {b}",
        Op.GE: lambda a, b: f"{a} >= {b}",
        Op.AND: lambda a, b: f"{a} and {b}",
        Op.SELECT: lambda c, a, b: f"{a} if {c} else {b}",
        Op.MAX: lambda a, b: f"max({a}, {b})",
        Op.MIN: lambda a, b: f"min({a}, {b})",
        Op.ABS: lambda a: f"abs({a})",
        Op.COPYSIGN: lambda a, b: f"math.copysign({a}, {b})",
    }


@dataclass(frozen=True)
class PythonTarget:
    """``<package>/python.py`` (``numba=False``) or ``<package>/numba.py``."""

    numba: bool
    template_dir: str = "python"

    @property
    def name(self) -> str:
        return "numba" if self.numba else "python"

    def render(self, kernels: Sequence[CostedKernel], ctx: EmitContext) -> dict[str, str]:
        printer = Printer(_ops(ieee_helpers=not self.numba))
        views = []
        for ck in kernels:
            k = ck.kernel
            lines, stores = kernel_lines(k, printer)
            statements = [f"{lhs} = {rhs}" for lhs, rhs, _ in lines]
            statements += [f"{lhs} = {rhs}" for lhs, rhs in stores]
            params = ", ".join(p.name for p in (*k.inputs, *k.outputs))
            views.append(KernelView(k.name, params, doc_lines(ck, ctx), statements))
        text = render_template(
            self.template_dir,
            "kernels.py.jinja",
            "#",
            kernels=views,
            numba=self.numba,
            package=ctx.package,
        )
        # Both Python targets write the same package __init__, so either alone
        # gives an importable package.
        init = render_template(
            self.template_dir,
            "__init__.py.jinja",
            "#",
            names=[ck.kernel.name for ck in kernels],
            package=ctx.package,
        )
        return {
            f"python/{ctx.package}/{self.name}.py": text,
            f"python/{ctx.package}/__init__.py": init,
        }
