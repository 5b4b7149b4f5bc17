"""What every target shares: the printer of instructions, the printing of a
:class:`~spatialgen.emit.body.Body` as statements, the documentation every form
states, the record of each function a build writes, and the Jinja environment.

A target turns bodies into files. Templates only lay files out from prepared
lines; they hold no logic.

    Printer(op table, literal)  .operand(a) .instr(ins)
    statements(body, printer, Syntax) -> [str]
    Emitted(kernel, target, form, precision, symbol, path, procs)
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from importlib import resources

import jinja2

import spatialgen
from spatialgen.cost import CostedKernel
from spatialgen.emit.body import Assign, Body, Comment, Store
from spatialgen.ir import BOOLEAN, Input, Instr, Op, Operand, Temp

TEMP_PREFIX = "_t"  # no user name may start with "_", so temporaries cannot collide

FLOAT64 = "float64"
FLOAT32 = "float32"


@dataclass(frozen=True)
class EmitContext:
    """What a target needs besides the kernels."""

    package: str  # Python package and C file stem, e.g. "spatialkernels"
    convention: str  # name of the cost convention the kernels were optimized for
    # What every exported C symbol starts with, so that the kernels link beside a
    # user's own quat_mul; None: the package's name and "_" (spatialkernels_quat_mul).
    c_prefix: str | None = None
    # the generated package's __version__: spatialgen's, a source (no timestamp: output is pure)
    version: str = field(default_factory=lambda: spatialgen.__version__)

    def c_symbol(self, name: str) -> str:
        """The exported C name of the function ``name``."""
        return (f"{self.package}_" if self.c_prefix is None else self.c_prefix) + name


@dataclass(frozen=True)
class Emitted:
    """One function a build writes, as verification calls it.

    ``form`` is ``scalar`` (one element), ``batch`` (C: n elements with strides),
    ``gufunc`` or ``gufunc_parallel`` (Numba generalized ufuncs), ``scheduled``
    (the kernel in the order of a schedule on ``procs`` processors), ``soa`` (n
    elements, each operand component-major: C and Numba), or ``fma`` and
    ``batch_fma`` (C: the FMA form, one element and n elements with strides).
    """

    kernel: str
    target: str
    form: str
    precision: str
    symbol: str
    path: str
    procs: int | None = None


OpTable = Mapping[Op, Callable[..., str]]


def infix(symbol: str) -> Callable[[str, str], str]:
    """``a <symbol> b``."""
    return lambda a, b: f"{a} {symbol} {b}"


def call(function: str) -> Callable[..., str]:
    """``function(a, ...)``."""
    return lambda *args: f"{function}({', '.join(args)})"


def op_table(
    symbols: Mapping[Op, str], functions: Mapping[Op, str]
) -> dict[Op, Callable[..., str]]:
    """A target's op table: operators printed infix, the rest as calls."""
    table = {op: infix(s) for op, s in symbols.items()}
    table.update({op: call(f) for op, f in functions.items()})
    return table


# The operators C and Python spell alike.
ARITHMETIC = {Op.ADD: "+", Op.SUB: "-", Op.MUL: "*", Op.GT: ">", Op.GE: ">="}


def literal(x: float) -> str:
    """A float literal that reads back to the same double in Python and C."""
    text = repr(float(x))
    return f"({text})" if x < 0 else text


class Printer:
    """Prints operands and instructions through a per-target op table, with the
    target's way of writing a literal (``2.0`` in double, ``2.0f`` in C's float).

    A ``SCALE`` is printed here, the same for every target: ``-x`` for a
    negation, ``2.0 * x`` for a doubling (free in the paper's count).
    """

    def __init__(self, ops: OpTable, literal: Callable[[float], str] = literal) -> None:
        self.ops = ops
        self.literal = literal

    def operand(self, a: Operand) -> str:
        if isinstance(a, Input):
            return f"{a.port}[{a.index}]"
        if isinstance(a, Temp):
            return f"{TEMP_PREFIX}{a.id}"
        return self.literal(a)

    def instr(self, ins: Instr) -> str:
        if ins.op is Op.SCALE:
            x, k = self.operand(ins.args[0]), float(ins.args[1])  # type: ignore[arg-type]
            return f"-{x}" if k == -1.0 else f"{self.literal(k)} * {x}"
        return self.ops[ins.op](*[self.operand(a) for a in ins.args])


@dataclass(frozen=True)
class Syntax:
    """How a target writes a statement: ``assign`` formats ``{kind} {lhs} {rhs}``
    (``kind`` is ``real`` or ``boolean``), ``comment`` opens a line comment,
    ``end`` closes a statement, ``unread`` formats an input the body never reads
    (empty: nothing is written)."""

    assign: str
    comment: str
    end: str
    real: str
    boolean: str
    unread: str = ""


def statements(body: Body, printer: Printer, syntax: Syntax) -> list[str]:
    """The body's lines as the target's statements, with each line's note."""
    out = [syntax.unread.format(name) for name in body.unread] if syntax.unread else []
    for line in body.lines:
        if isinstance(line, Comment):
            out.append(f"{syntax.comment} {line.text}")
        elif isinstance(line, Assign):
            kind = syntax.boolean if line.instr.op in BOOLEAN else syntax.real
            lhs, rhs = printer.operand(line.instr.dest), printer.instr(line.instr)
            text = syntax.assign.format(kind=kind, lhs=lhs, rhs=rhs) + syntax.end
            out.append(f"{text}  {syntax.comment} {line.note}" if line.note else text)
        elif isinstance(line, Store):
            out.append(f"{line.port}[{line.index}] = {printer.operand(line.value)}{syntax.end}")
    return out


def doc_lines(ck: CostedKernel, ctx: EmitContext) -> list[str]:
    """The documentation every form states, as plain lines: the operation's own
    text, the paper section, the cost, and the arguments with their layouts."""
    k = ck.kernel
    lines = k.doc.splitlines() or [k.name]
    lines.append("")
    if k.section:
        lines.append(f"Reproduces Funda & Paul (1988), Sec. {k.section}.")
    lines.append(f"Cost (paper convention): {ck.paper.summary()}.")
    if ctx.convention != "paper":
        lines.append(f"Cost ({ctx.convention} convention, optimized for): {ck.counts.summary()}.")
    lines.append("")
    lines.append("Args:")
    for p in k.inputs:
        lines.append(f"    {p.name}: {p.layout.name}, {p.layout.size} values {p.layout.fields}")
    for p in k.outputs:
        lines.append(
            f"    {p.name}: {p.layout.name}, {p.layout.size} values {p.layout.fields} (written)"
        )
    return lines


def jinja_env(target_dir: str) -> jinja2.Environment:
    """Strict, predictable Jinja over one folder of ``templates/``."""
    root = resources.files("spatialgen.templates") / target_dir
    return jinja2.Environment(
        loader=jinja2.FileSystemLoader(str(root)),
        undefined=jinja2.StrictUndefined,
        trim_blocks=True,
        lstrip_blocks=True,
        keep_trailing_newline=True,
        autoescape=False,
    )


def render_template(
    target_dir: str, template: str, comment: str, end: str = "", **view: object
) -> str:
    """Render ``templates/<target_dir>/<template>`` after the shared preamble, a
    comment opened by ``comment`` and closed by ``end`` on each line."""
    text = jinja_env(target_dir).get_template(template).render(**view)
    preamble = (
        f"{comment} Generated by spatialgen from templates/{target_dir}/{template}.{end}\n"
        f"{comment} Do not edit: change the specification and run `spatialgen build`.{end}\n"
    )
    return preamble + text
