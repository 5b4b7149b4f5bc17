"""The Python targets: pure Python (``math`` only) and Numba (``@njit``).

    PythonTarget(numba=False) -> python/<package>/python.py, scheduled.py, _pure.py
    PythonTarget(numba=True)  -> python/<package>/numba.py, scheduled_numba.py, batch.py,
                                 _jit.py
    (both)                    -> python/<package>/__init__.py

Both print the same lines; they differ in the decorator and in how a division by
zero and the square root of a negative number are written: Numba with
``error_model="numpy"`` follows IEEE 754 (NaN, inf) like C, and the pure-Python
kernels call two small helpers that do the same instead of raising. Every
scalar function checks its arguments before it touches them. The runtime
helpers are ordinary modules (:mod:`spatialgen.runtime`) copied into the package.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from importlib import resources

from spatialgen.emit.base import (
    ARITHMETIC,
    FLOAT32,
    FLOAT64,
    EmitContext,
    Emitted,
    OpTable,
    Printer,
    Syntax,
    call,
    doc_lines,
    infix,
    op_table,
    render_template,
    statements,
)
from spatialgen.emit.batch import (
    F32_SUFFIX,
    dim_symbol,
    fresh,
    gufunc_signature,
    layout_phrase,
    public_signature,
)
from spatialgen.emit.body import Body, scheduled, sequential
from spatialgen.emit.unit import Emission, Unit
from spatialgen.ir import Kernel, Op

# The kernels poses.py converts with: it is written when the build has them.
POSE_KERNELS = {"qv_from_mat34", "ht_from_mat34", "qv_to_mat34", "ht_to_mat34"}

PYTHON_SYNTAX = Syntax(assign="{lhs} = {rhs}", comment="#", end="", real="", boolean="")


def _ops(ieee_helpers: bool) -> OpTable:
    """Python's operators and the ``math`` functions; division and square root through
    the IEEE 754 helpers of the pure-Python target (Numba follows IEEE 754 itself)."""
    functions = {
        Op.SIN: "math.sin", Op.COS: "math.cos", Op.ATAN2: "math.atan2", Op.MAX: "max",
        Op.MIN: "min", Op.ABS: "abs", Op.COPYSIGN: "math.copysign",
        Op.SQRT: "_sqrt" if ieee_helpers else "math.sqrt",
    }  # fmt: skip
    table = op_table({**ARITHMETIC, Op.AND: "and"}, functions)
    table[Op.DIV] = call("_div") if ieee_helpers else infix("/")
    table[Op.SELECT] = lambda c, a, b: f"{a} if {c} else {b}"
    return table


def _f32_literal(x: float) -> str:
    return f"_F({float(x)!r})"


# Numba's float32 forms: numpy's functions keep float32, literals are float32.
_OPS_F32: OpTable = {
    **_ops(ieee_helpers=False),
    **op_table(
        {},
        {
            Op.SQRT: "np.sqrt",
            Op.SIN: "np.sin",
            Op.COS: "np.cos",
            Op.ATAN2: "np.arctan2",
            Op.COPYSIGN: "np.copysign",
        },
    ),  # fmt: skip
}


def _escape_doc(line: str) -> str:
    """A docstring line that cannot end the docstring or start an escape."""
    return line.replace("\\", "\\\\").replace('"""', '\\"\\"\\"')


def _check(name: str, k: Kernel, what: str) -> list[str]:
    """The test of every argument of function ``name``, before any element is read or
    written, and the error that names every argument's layout."""
    args = [*k.inputs, *k.outputs]
    typed = " and ".join(f"_vector({p.name})" for p in args)
    sized = " or ".join(f"len({p.name}) != {p.layout.size}" for p in args)
    sizes = "; ".join(f"{p.name}: {p.layout.size} {what} ({p.layout.name})" for p in args)
    message = repr(f"{name}: expected {sizes}")
    return [f"if not ({typed}) or {sized}:", f"    raise ValueError({message})", *_signs(name, k)]


def _signs(name: str, k: Kernel) -> list[str]:
    """The test of every input whose elements must each be +1 or -1."""
    lines = []
    for p in k.inputs:
        if p.layout.signs:
            each = " and ".join(f"_sign({p.name}[{i}])" for i in range(p.layout.size))
            message = repr(f"{name}: each element of {p.name} must be +1.0 or -1.0")
            lines += [f"if not ({each}):", f"    raise ValueError({message})"]
    return lines


@dataclass(frozen=True)
class FunctionView:
    """One function as a template lays it out."""

    name: str
    params: str
    doc: list[str]
    statements: list[str]


@dataclass(frozen=True)
class GufuncView:
    """One kernel's element functions (float64, float32) and its gufunc layout."""

    name: str
    layout: str  # the gufunc's layout signature, with shape templates
    public: str  # the signature a user reads: (ht),(vec3)->(vec3)
    params: str  # the element functions' parameters
    templates: list[int]  # size of each shape template input
    functions: list[FunctionView]


def _params(k: Kernel) -> str:
    return ", ".join(p.name for p in (*k.inputs, *k.outputs))


@dataclass(frozen=True)
class PythonTarget:
    """``<package>/python.py`` (``numba=False``) or ``<package>/numba.py`` and its forms."""

    numba: bool
    template_dir: str = "python"

    @property
    def name(self) -> str:
        return "numba" if self.numba else "python"

    def _function(self, body: Body, doc: list[str], printer: Printer, what: str) -> FunctionView:
        lines = _check(body.name, body.kernel, what) + statements(body, printer, PYTHON_SYNTAX)
        return FunctionView(body.name, _params(body.kernel), [_escape_doc(x) for x in doc], lines)

    def _module(self, template: str, functions: list[FunctionView], ctx: EmitContext) -> str:
        return render_template(
            self.template_dir, template, "#", kernels=functions, numba=self.numba,
            package=ctx.package,
        )  # fmt: skip

    def render(self, units: Sequence[Unit], ctx: EmitContext) -> Emission:
        """The target's files and every function they define."""
        what = "float64 values" if self.numba else "values"
        printer = Printer(_ops(ieee_helpers=not self.numba))
        root = f"python/{ctx.package}"
        scalar_path = f"{root}/{self.name}.py"
        sched_path = f"{root}/{'scheduled_numba' if self.numba else 'scheduled'}.py"
        scalars, timed, entries = [], [], []
        for u in units:
            ck = u.costed
            scalars.append(self._function(sequential(ck.kernel), doc_lines(ck, ctx), printer, what))
            entries.append(Emitted(u.name, self.name, "scalar", FLOAT64, u.name, scalar_path))
            for s in u.schedules:
                body = scheduled(ck.kernel, s)
                doc = [
                    *_schedule_doc(ck.kernel, s.P, s.cycles, s.profile.name),
                    *doc_lines(ck, ctx),
                ]
                timed.append(self._function(body, doc, printer, what))
                entries.append(Emitted(u.name, self.name, "scheduled", FLOAT64, body.name,
                                       sched_path, s.P))  # fmt: skip
        runtime = "jit" if self.numba else "pure"
        files = {
            scalar_path: self._module(f"{self.name}.py.jinja", scalars, ctx),
            sched_path: self._module(sched_path.rsplit("/", 1)[1] + ".jinja", timed, ctx),
            f"{root}/_{runtime}.py": _runtime_copy(runtime),
            f"{root}/__init__.py": render_template(
                self.template_dir,
                "__init__.py.jinja",
                "#",
                names=[u.name for u in units],
                package=ctx.package,
                version=ctx.version,
            ),  # fmt: skip
            f"{root}/py.typed": "",  # PEP 561: the package states its own types
        }
        if self.numba and {u.name for u in units} >= POSE_KERNELS:
            files[f"{root}/poses.py"] = _runtime_copy("poses")
        if self.numba:
            views = [_gufunc_view(u, ctx) for u in units]
            files[f"{root}/batch.py"] = render_template(
                self.template_dir, "batch.py.jinja", "#", kernels=views, package=ctx.package
            )
            for u in units:
                for form, suffix in (("gufunc", ""), ("gufunc_parallel", "_parallel")):
                    for precision, p in ((FLOAT64, ""), (FLOAT32, F32_SUFFIX)):
                        symbol = u.name + p + suffix
                        entries.append(
                            Emitted(u.name, self.name, form, precision, symbol, f"{root}/batch.py")
                        )
        return Emission(files, entries)


def _schedule_doc(k: Kernel, procs: int, cycles: int, profile: str) -> list[str]:
    return [
        f"{k.name} as scheduled on {procs} processor{'s' if procs != 1 else ''} "
        "(Funda & Paul 1988, Sec. 4.3).",
        "",
        f"Schedule: P = {procs}, {cycles} cycles ({profile} latencies).",
        f"Same arguments and results as {k.name}: one block per cycle, each statement",
        "noting its processor; a free scaling follows the block computing its operand.",
        "",
    ]


def _runtime_copy(module: str) -> str:
    """The runtime module ``spatialgen/runtime/<module>.py``, copied into the package
    (as ``_<module>.py``, or ``poses.py``, the one users import)."""
    text = resources.files("spatialgen.runtime").joinpath(f"{module}.py").read_text("utf-8")
    return (
        f"# Copied by spatialgen from spatialgen/runtime/{module}.py.\n"
        "# Do not edit: change the original and run `spatialgen build`.\n" + text
    )


def _gufunc_view(u: Unit, ctx: EmitContext) -> GufuncView:
    k = u.costed.kernel
    layout, missing = gufunc_signature(k)
    taken = {p.name for p in (*k.inputs, *k.outputs)}
    shape_params = []
    for p in missing:
        name = fresh(f"{dim_symbol(p)}_shape", taken)
        taken.add(name)
        shape_params.append(name)
    params = ", ".join([*(p.name for p in k.inputs), *shape_params, *(p.name for p in k.outputs)])
    wrong = " or ".join(f"{p.name}.shape[0] != {p.layout.size}" for p in k.inputs) or "False"
    message = f"{k.name}: expected " + "; ".join(layout_phrase(p) for p in k.inputs)
    doc = [
        f"{k.name} on arrays: a generalized ufunc {public_signature(k)}.",
        "",
        *(f"    {layout_phrase(p)}" for p in (*k.inputs, *k.outputs)),
        "",
        f"Cost per element (paper convention): {u.costed.paper.summary()}.",
    ]
    functions = []
    for kernel, suffix, printer, note in (
        (k, "", Printer(_ops(ieee_helpers=False)), ""),
        (u.float32, F32_SUFFIX, Printer(_OPS_F32, literal=_f32_literal), " (float32)"),
    ):
        check = [f"if {wrong}:", f"    raise ValueError({(message + note)!r})"]
        check += _signs(k.name + suffix, k)
        lines = check + statements(sequential(kernel), printer, PYTHON_SYNTAX)
        fdoc = doc if not suffix else [f"{k.name}{suffix}: {k.name} in float32 arithmetic."]
        functions.append(FunctionView(f"_{k.name}{suffix}", params,
                                      [_escape_doc(x) for x in fdoc], lines))  # fmt: skip
    return GufuncView(k.name, layout, public_signature(k), params,
                      [p.layout.size for p in missing], functions)  # fmt: skip
