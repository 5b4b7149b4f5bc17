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
    render_template,
)
from spatialgen.emit.batch import (
    F32_SUFFIX,
    dim_symbol,
    fresh,
    gufunc_signature,
    layout_phrase,
    public_signature,
)
from spatialgen.ir import Op


def _ops(ieee_helpers: bool) -> OpTable:
    return {
        Op.ADD: lambda a, b: f"{a} + {b}",
        Op.SUB: lambda a, b: f"{a} - {b}",
        Op.MUL: lambda a, b: f"{a} * {b}",
        Op.DIV: (lambda a, b: f"_div({a}, {b})") if ieee_helpers else (lambda a, b: f"{a} / {b}"),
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


def _f32_literal(x: float) -> str:
    return f"_F({float(x)!r})"


# Numba's float32 forms: numpy's functions keep float32, literals are float32.
_OPS_F32: OpTable = {
    **_ops(ieee_helpers=False),
    Op.SQRT: lambda a: f"np.sqrt({a})",
    Op.SIN: lambda a: f"np.sin({a})",
    Op.COS: lambda a: f"np.cos({a})",
    Op.ATAN2: lambda a, b: f"np.arctan2({a}, {b})",
    Op.COPYSIGN: lambda a, b: f"np.copysign({a}, {b})",
}


@dataclass(frozen=True)
class GufuncView:
    """One kernel's batched forms as the batch template lays them out."""

    name: str
    layout: str  # the gufunc's layout signature, with shape templates
    public: str  # the signature a user reads: (ht),(vec3)->(vec3)
    params: str  # the element function's parameters
    check: str  # the condition under which the core sizes are wrong
    message: str  # the error then raised
    templates: list[tuple[str, int]]  # (symbol, size) of each shape template input
    doc: list[str]
    f64: list[str]  # the body in float64
    f32: list[str]  # the body in float32


def _gufunc_view(ck: CostedKernel, printer: Printer, printer32: Printer) -> GufuncView:
    k = ck.kernel
    layout, missing = gufunc_signature(k)
    taken = {p.name for p in (*k.inputs, *k.outputs)} | {f"t{i}" for i in range(len(k.body))}
    shape_params = []
    for p in missing:
        name = fresh(f"{dim_symbol(p)}_shape", taken)
        taken.add(name)
        shape_params.append(name)
    params = ", ".join([*(p.name for p in k.inputs), *shape_params, *(p.name for p in k.outputs)])
    checks = [f"{p.name}.shape[0] != {p.layout.size}" for p in k.inputs]
    message = f"{k.name}: expected " + "; ".join(layout_phrase(p) for p in k.inputs)
    bodies = []
    for pr in (printer, printer32):
        lines, stores = kernel_lines(k, pr)
        bodies.append([f"{lhs} = {rhs}" for lhs, rhs, _ in lines] + [
            f"{lhs} = {rhs}" for lhs, rhs in stores
        ])
    doc = [
        f"{k.name} on arrays: a generalized ufunc {public_signature(k)}.",
        "",
        *(f"    {layout_phrase(p)}" for p in (*k.inputs, *k.outputs)),
        "",
        f"Cost per element (paper convention): {ck.paper.summary()}.",
    ]
    return GufuncView(
        k.name, layout, public_signature(k), params, " or ".join(checks) or "False",
        message, [(dim_symbol(p), p.layout.size) for p in missing], doc, *bodies,
    )  # fmt: skip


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
        files = {
            f"python/{ctx.package}/{self.name}.py": text,
            f"python/{ctx.package}/__init__.py": init,
        }
        if self.numba:
            printer32 = Printer(_OPS_F32, literal=_f32_literal)
            gufuncs = [_gufunc_view(ck, printer, printer32) for ck in kernels]
            files[f"python/{ctx.package}/batch.py"] = render_template(
                self.template_dir, "batch.py.jinja", "#", kernels=gufuncs, package=ctx.package,
                f32=F32_SUFFIX,
            )  # fmt: skip
        return files
