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

from collections.abc import Callable, Sequence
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
    gufunc_signature,
    layout_phrase,
    public_signature,
)
from spatialgen.emit.body import Body, scheduled, sequential
from spatialgen.emit.unit import Emission, Unit
from spatialgen.ir import Input, Kernel, Op, Operand
from spatialgen.layouts import Port

# The kernels poses.py converts with: it is written when the build has them.
POSE_KERNELS = {"qv_from_mat34", "ht_from_mat34", "qv_to_mat34", "ht_to_mat34"}

# The structure-of-arrays forms, ``batch.<kernel>_soa`` (as the package's _jit.py names them).
SOA_SUFFIX = "_soa"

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


def _local(port: str, index: int) -> str:
    """The local that input value ``port[index]`` is loaded into: ``_T_0`` (no user
    name starts with ``_``, and the digits after the last ``_`` are the index)."""
    return f"_{port}_{index}"


class _LocalPrinter(Printer):
    """Prints input ``X[k]`` as its local ``_X_k`` (see :func:`_loads`)."""

    def operand(self, a: Operand) -> str:
        if isinstance(a, Input):
            return _local(a.port, a.index)
        return super().operand(a)


def _loads(k: Kernel, element: Callable[[str, int], str]) -> list[str]:
    """Every input value the body reads, loaded once into its local, before any
    output is written, ``element(port, index)`` the expression of one value.

    Numba types and lowers each subscript on its own: a value read by several
    instructions and subscripted each time cost a third of a kernel's compile time
    (two thirds of the lowering of the 32-composition chain). Read first, an input
    may also be the output: ``qv_compose(A, B, A)`` reads A whole before it writes."""
    read: set[Input] = {a for ins in k.body for a in ins.args if isinstance(a, Input)}
    read |= {a for _, _, a in k.results if isinstance(a, Input)}
    order = {p.name: j for j, p in enumerate(k.inputs)}
    ordered = sorted(read, key=lambda a: (order[a.port], a.index))
    return [f"{_local(a.port, a.index)} = {element(a.port, a.index)}" for a in ordered]


def _check(name: str, k: Kernel, what: str, numba: bool) -> list[str]:
    """The test of every argument of function ``name``, before any element is read or
    written, and the error that names every argument's layout.

    Under Numba the test's types are constants of the arguments' types, but Numba
    types the whole body whatever they are, and a body on a 2-D array or into a
    read-only one does not type: so each argument is then rebound to itself where
    the test passes and to an empty array where it fails (``_operand``,
    ``_output``), and a bad argument is this ValueError, not Numba's TypingError."""
    args = [*k.inputs, *k.outputs]
    outputs = {p.name for p in k.outputs} if numba else set()
    typed = " and ".join(f"_writable_vector({p.name}, {p.layout.size})" if p.name in outputs
                         else f"_vector({p.name}, {p.layout.size})" for p in args)  # fmt: skip
    sizes = "; ".join(f"{p.name}: {p.layout.size} {'writable ' * (p.name in outputs)}{what} "
                      f"({p.layout.name})" for p in args)  # fmt: skip
    message = repr(f"{name}: expected {sizes}")
    rebound = [f"{p.name} = {'_output' if p.name in outputs else '_operand'}({p.name})"
               for p in args if numba]  # fmt: skip
    return [f"if not ({typed}):", f"    raise ValueError({message})", *rebound,
            *_signs(name, k)]  # fmt: skip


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
    decorator: str = ""


@dataclass(frozen=True)
class GufuncView:
    """One kernel's batched forms: element functions, gufunc loops and
    structure-of-arrays loops (float64, float32 each), and their layouts."""

    name: str
    layout: str  # the gufunc's layout signature, with shape templates
    public: str  # the signature a user reads: (ht),(vec3)->(vec3)
    templates: list[int]  # size of each shape template input
    functions: list[FunctionView]  # in the order they are defined
    loops: tuple[str, str]  # the gufunc loops, float64 and float32
    soa: tuple[str, str]  # the structure-of-arrays loops, float64 and float32
    soa_ports: str  # the inputs and the outputs, (name, size, layout) each, as Python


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
        loads = _loads(body.kernel, lambda port, i: f"{port}[{i}]")
        lines = [*_check(body.name, body.kernel, what, self.numba), *loads,
                 *statements(body, printer, PYTHON_SYNTAX)]  # fmt: skip
        return FunctionView(body.name, _params(body.kernel), [_escape_doc(x) for x in doc], lines)

    def _module(self, template: str, functions: list[FunctionView], ctx: EmitContext) -> str:
        return render_template(
            self.template_dir, template, "#", kernels=functions, numba=self.numba,
            package=ctx.package,
        )  # fmt: skip

    def render(self, units: Sequence[Unit], ctx: EmitContext) -> Emission:
        """The target's files and every function they define."""
        what = "float64 values" if self.numba else "values"
        printer = _LocalPrinter(_ops(ieee_helpers=not self.numba))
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
                for precision in (FLOAT64, FLOAT32):  # one function, the dtype picks the loop
                    entries.append(Emitted(u.name, self.name, "soa", precision, u.name + SOA_SUFFIX,
                                           f"{root}/batch.py"))  # fmt: skip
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


def _sign_test(name: str, k: Kernel, element: Callable[[str, int], str]) -> list[tuple[str, str]]:
    """(condition, message) per input whose values must each be +1 or -1, with
    ``element(port, index)`` the expression of one value."""
    return [
        (" and ".join(f"_sign({element(p.name, i)})" for i in range(p.layout.size)),
         f"{name}: each element of {p.name} must be +1.0 or -1.0")
        for p in k.inputs if p.layout.signs
    ]  # fmt: skip


def _gufunc_loop(k: Kernel, name: str, element: str, missing: Sequence[Port], real: str,
                 itemsize: int, message: str) -> list[str]:  # fmt: skip
    """The statements of numpy's inner loop over ``element``: the sizes checked once,
    then one call per element on views of its operands: at constant offsets and steps
    when the elements lie back to back (C-contiguous operands, the common case: with
    constant steps LLVM vectorizes the loop across elements), at the given steps
    otherwise."""
    args = [*k.inputs, *missing, *k.outputs]
    symbols = list(dict.fromkeys(dim_symbol(p) for p in args))
    templates = range(len(k.inputs), len(k.inputs) + len(missing))
    operands = [(j, p) for j, p in enumerate(args) if j not in templates]
    lines = []
    if k.inputs:
        wrong = " or ".join(f"_dims[{1 + symbols.index(dim_symbol(p))}] != {p.layout.size}"
                            for p in k.inputs)  # fmt: skip
        lines += [f"if {wrong}:", f"    _fail({message!r})", "    return"]
    lines += [f"_a{j}, _s{j}, _c{j} = _args[{j}], _steps[{j}], _steps[{len(args) + j}]"
              for j, _ in operands]  # fmt: skip
    position = {p.name: j for j, p in operands}

    def body(step: Callable[[int], str], stride: Callable[[int], str]) -> list[str]:
        views = [f"    _x{j} = _view(_a{j}, _i * {step(j)}, {p.layout.size}, {stride(j)}, {real})"
                 for j, p in operands]  # fmt: skip
        signs = []
        for test, text in _sign_test(name, k, lambda port, i: f"_x{position[port]}[{i}]"):
            signs += [f"    if not ({test}):", f"        _fail({text!r})", "        return"]
        call = f"    {element}({', '.join(f'_x{j}' for j, _ in operands)})"
        return ["for _i in range(_dims[0]):", *views, *signs, call]

    size = dict(operands)
    packed = [f"_c{j} == {itemsize} and _s{j} == {p.layout.size * itemsize}" for j, p in operands]
    lines += [f"if {' and '.join(packed)}:",
              *(f"    {x}" for x in body(lambda j: str(size[j].layout.size * itemsize),
                                         lambda j: str(itemsize)))]  # fmt: skip
    lines += ["else:", *(f"    {x}" for x in body(lambda j: f"_s{j}", lambda j: f"_c{j}"))]
    return lines


def _soa_loop(k: Kernel, name: str, element: str) -> list[str]:
    """The loop over the elements of component-major operands: the element function on
    the columns ``X[:, _i]``, inlined by LLVM, which vectorizes the loop across
    elements where the body allows. It returns, touching nothing, 1 when an operand's
    shape is not ``(size, N)`` and 2 when an output overlaps another operand (the
    caller then says which, or computes into a buffer), else 0 when it is done."""
    ports = [*k.inputs, *k.outputs]
    first = ports[0].name
    wrong = [f"{p.name}.shape[0] != {p.layout.size}" for p in ports]
    wrong += [f"{p.name}.shape[1] != _n" for p in ports[1:]]
    shared = [f"_overlap({o.name}, {p.name})" for j, o in enumerate(k.outputs)
              for p in (*k.inputs, *k.outputs[:j])]  # fmt: skip
    lines = [f"_n = {first}.shape[1]", f"if {' or '.join(wrong)}:", "    return 1"]
    if shared:
        lines += [f"if {' or '.join(shared)}:", "    return 2"]
    lines.append("for _i in range(_n):")
    for test, text in _sign_test(name, k, lambda port, i: f"{port}[{i}, _i]"):
        lines += [f"    if not ({test}):", f"        raise ValueError({text!r})"]
    call = f"    {element}({', '.join(f'_column({p.name}, _i)' for p in ports)})"
    return [*lines, call, "return 0"]


def _gufunc_view(u: Unit, ctx: EmitContext) -> GufuncView:
    k = u.costed.kernel
    layout, missing = gufunc_signature(k)
    message = f"{k.name}: expected " + "; ".join(layout_phrase(p) for p in k.inputs)
    ports = [*k.inputs, *k.outputs]
    cost = f"Cost per element (paper convention): {u.costed.paper.summary()}."
    doc = [
        f"{k.name} on arrays: a generalized ufunc {public_signature(k)}.",
        "",
        *(f"    {layout_phrase(p)}" for p in ports),
        "",
        cost,
    ]
    soa_doc = [
        f"{k.name}{SOA_SUFFIX}: {k.name} on structure-of-arrays operands (SIMD across elements).",
        "",
        "Each operand is one C-contiguous (size, N) array, component-major: X[k, i]",
        "is value k of element i.",
        "",
        *(f"    {p.name}: ({p.layout.size}, N) {p.layout.name} {p.layout.fields}" for p in ports),
        "",
        "All operands float64 or all float32 (each dtype has its loop). The outputs are",
        "allocated, or given with out= (a tuple for several); an output that overlaps",
        "an input is computed into a buffer. Anything else (another shape, dtype or",
        "layout, such as X.T of an (N, size) array) raises before any value is read.",
        "",
        "The loop over i runs the scalar body on the values X[k, i], the same",
        "instructions per element in the same order (no fastmath, no fused",
        "multiply-add), so the results are the scalar kernel's bit for bit; LLVM",
        "vectorizes it across elements (4 or 8 per instruction with AVX2/AVX-512)",
        "unless the body calls a function it cannot vectorize (sin, cos, atan2).",
        "",
        cost,
    ]
    params = _params(k)
    functions, loops, soa = [], [], []
    for kernel, suffix, printer, real, itemsize, note in (
        (k, "", _LocalPrinter(_ops(ieee_helpers=False)), "np.float64", 8, ""),
        (u.float32, F32_SUFFIX, _LocalPrinter(_OPS_F32, literal=_f32_literal), "_F", 4,
         " (float32)"),
    ):  # fmt: skip
        name = k.name + suffix
        element = f"_{name}"
        body = sequential(kernel)
        edoc = [f"{name}: one element of {k.name}'s batched forms (the scalar body)."]
        lines = [*_loads(kernel, lambda port, i: f"{port}[{i}]"),
                 *statements(body, printer, PYTHON_SYNTAX)]  # fmt: skip
        functions.append(FunctionView(element, params, [_escape_doc(x) for x in edoc], lines,
                                      "@_jit"))  # fmt: skip
        loop_doc = doc if not suffix else [f"{name}: the gufunc loop of {k.name} in float32."]
        loops.append(f"__loop{element}")
        functions.append(FunctionView(
            loops[-1], "_args, _dims, _steps, _data", [_escape_doc(x) for x in loop_doc],
            _gufunc_loop(k, name, element, missing, real, itemsize, message + note),
        ))  # fmt: skip
        sdoc = soa_doc if not suffix else [f"{k.name}{SOA_SUFFIX} in float32 (float32 operands)."]
        soa.append(f"__soa{element}")
        lines = _soa_loop(k, k.name + SOA_SUFFIX, element)
        functions.append(FunctionView(soa[-1], params, [_escape_doc(x) for x in sdoc], lines))
    described = [(p.name, p.layout.size, f"{p.layout.name} {p.layout.fields}") for p in ports]
    soa_ports = repr((tuple(described[: len(k.inputs)]), tuple(described[len(k.inputs):])))
    return GufuncView(k.name, layout, public_signature(k), [p.layout.size for p in missing],
                      functions, (loops[0], loops[1]), (soa[0], soa[1]), soa_ports)  # fmt: skip
