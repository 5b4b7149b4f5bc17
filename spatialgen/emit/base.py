"""What every target shares: the interface, the Jinja environment, and the flat
view model that templates loop over.

A target turns the optimized kernels into files. It has a name, a template
folder, and an expression printer (an op table); templates only lay files out
from prepared lines (``KernelView``), they hold no logic.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from importlib import resources
from typing import Protocol

import jinja2

from spatialgen.cost import Counts
from spatialgen.ir import BOOLEAN, Input, Instr, Kernel, Op, Operand, Temp


@dataclass(frozen=True)
class EmitContext:
    """What a target needs besides the kernels."""

    package: str  # Python package and C file stem, e.g. "spatialkernels"
    convention: str  # name of the cost convention the kernels were optimized for


@dataclass(frozen=True)
class CostedKernel:
    """A kernel with its counts under the paper's convention (stated in its docs)
    and under the build's convention."""

    kernel: Kernel
    paper: Counts
    counts: Counts


@dataclass(frozen=True)
class KernelView:
    """The flat, pre-rendered view of one kernel that a template loops over."""

    name: str
    params: str  # the rendered parameter list
    doc: list[str]  # lines of the docstring or comment
    statements: list[str]  # one per instruction, then one per output element


class Target(Protocol):
    @property
    def name(self) -> str: ...

    @property
    def template_dir(self) -> str: ...

    def render(self, kernels: Sequence[CostedKernel], ctx: EmitContext) -> dict[str, str]:
        """Files (path relative to the output folder -> text)."""
        ...


OpTable = Mapping[Op, Callable[..., str]]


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
            return f"t{a.id}"
        return self.literal(a)

    def instr(self, ins: Instr) -> str:
        if ins.op is Op.SCALE:
            x, k = self.operand(ins.args[0]), float(ins.args[1])  # type: ignore[arg-type]
            return f"-{x}" if k == -1.0 else f"{self.literal(k)} * {x}"
        return self.ops[ins.op](*[self.operand(a) for a in ins.args])


def doc_lines(ck: CostedKernel, ctx: EmitContext) -> list[str]:
    """The documentation every target states, as plain lines."""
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


def kernel_lines(
    kernel: Kernel, printer: Printer
) -> tuple[list[tuple[str, str, bool]], list[tuple[str, str]]]:
    """(lhs, rhs, is a condition) per instruction, (element, value) per output."""
    lines = [
        (printer.operand(ins.dest), printer.instr(ins), ins.op in BOOLEAN) for ins in kernel.body
    ]
    stores = [(f"{port}[{i}]", printer.operand(a)) for port, i, a in kernel.results]
    return lines, stores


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
