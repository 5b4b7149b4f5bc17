"""Scheduled kernels: each kernel's statements laid out as a parallel schedule runs them.

    [(Kernel, Schedule)...] --render_scheduled(ctx, targets)--> files
        schedules/<kernel>_p<P>.txt          the Procedure-style listing (Sec. 4.3)
        schedules/<kernel>_p<P>.json         every slot: instruction, operands, cycle, processor
        python/<package>/scheduled.py        "python" in targets (math only)
        python/<package>/scheduled_numba.py  "numba" in targets (@njit)
        c/<package>_scheduled.{h,c}          "c" in targets (C99, libm only)

A scheduled kernel ``<kernel>_p<P>`` takes the same arguments as ``<kernel>`` and
computes the same values with the same statements; only their order differs: one
block per cycle, opened by ``cycle c: k busy``, each statement noting its processor.
A free ``SCALE`` (negation, doubling) takes no slot; it is printed right after the
block that computes its operand (before cycle 1 when its operand is an input), so
that every statement reads values already computed. The output stores come last.
The op tables are the sequential targets' own (:data:`spatialgen.emit.c.C_OPS`,
:func:`spatialgen.emit.python._ops`), so both print each instruction alike.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from spatialgen.cost import CONVENTIONS, PAPER
from spatialgen.emit.base import (
    CostedKernel,
    EmitContext,
    Printer,
    doc_lines,
    render_template,
)
from spatialgen.emit.c import C_OPS
from spatialgen.emit.c import _params as c_params
from spatialgen.emit.python import _ops as python_ops
from spatialgen.ir import BOOLEAN, Input, Instr, Kernel, Op, Operand, Temp
from spatialgen.schedule import Schedule, ScheduleError, Slot, validate

TEMPLATE_DIR = "scheduled"


@dataclass(frozen=True)
class ScheduledView:
    """The flat, pre-rendered view of one scheduled kernel that a template loops over."""

    name: str  # <kernel>_p<P>
    params: str  # the rendered parameter list
    doc: list[str]  # lines of the docstring or comment
    statements: list[str]  # cycle comments, statements, free scalings, output stores


@dataclass(frozen=True)
class _Line:
    """One statement of a scheduled body before a target prints it."""

    instr: Instr
    note: str  # "P3" or "free"


@dataclass(frozen=True)
class _Block:
    """The statements of one cycle, then the free scalings its results make ready."""

    cycle: int
    busy: int
    issued: tuple[_Line, ...]
    free: tuple[_Line, ...]


@dataclass(frozen=True)
class _Plan:
    """A scheduled body in target-neutral form."""

    kernel: Kernel
    schedule: Schedule
    before: tuple[_Line, ...]  # free scalings of inputs and literals
    blocks: tuple[_Block, ...]


def scheduled_name(kernel: Kernel, schedule: Schedule) -> str:
    """``<kernel>_p<P>``, the name of a scheduled kernel and the stem of its files.

    Args:
        kernel: the kernel.
        schedule: a schedule of it.
    """
    return f"{kernel.name}_p{schedule.P}"


def _plan(kernel: Kernel, schedule: Schedule) -> _Plan:
    """Order the kernel's statements by the schedule; the free scalings follow the
    block that computes their operand (a chain of them follows its base)."""
    if schedule.kernel_name != kernel.name:
        raise ScheduleError(f"a schedule of {schedule.kernel_name} given for {kernel.name}")
    validate(schedule, kernel)
    computed_in: dict[Temp, int] = {s.instr.dest: s.cycle for s in schedule.slots}
    free_after: dict[int, list[_Line]] = {}
    for ins in kernel.body:  # program order keeps a scaling of a scaling after its operand
        if ins.op is Op.SCALE:
            base: Operand = ins.args[0]
            cycle = computed_in.get(base, 0) if isinstance(base, Temp) else 0
            computed_in[ins.dest] = cycle
            free_after.setdefault(cycle, []).append(_Line(ins, "free"))
    by_cycle: dict[int, list[Slot]] = {}
    for s in schedule.slots:
        by_cycle.setdefault(s.cycle, []).append(s)
    blocks = []
    for c in range(1, schedule.cycles + 1):
        issued = sorted(by_cycle.get(c, []), key=lambda s: s.processor)
        blocks.append(
            _Block(
                c,
                len(issued),
                tuple(_Line(s.instr, f"P{s.processor}") for s in issued),
                tuple(free_after.get(c, [])),
            )
        )
    return _Plan(kernel, schedule, tuple(free_after.get(0, [])), tuple(blocks))


def _body(
    plan: _Plan, printer: Printer, statement: str, comment: str, unused: Sequence[str] = ()
) -> list[str]:
    """The printed body of one scheduled kernel.

    Args:
        plan: the ordered statements.
        printer: the target's printer.
        statement: a format with ``{kind}``, ``{lhs}`` and ``{rhs}`` (``kind`` is
            ``int`` for a condition, ``double`` otherwise; Python ignores it).
        comment: the target's line-comment opener.
        unused: statements that come first (C's ``(void)x;`` for an unread input).
    """

    def line(x: _Line) -> str:
        kind = "int" if x.instr.op in BOOLEAN else "double"
        text = statement.format(
            kind=kind, lhs=printer.operand(x.instr.dest), rhs=printer.instr(x.instr)
        )
        return f"{text}  {comment} {x.note}"

    lines = list(unused)
    if plan.before:
        lines.append(f"{comment} free scalings of the inputs")
        lines += [line(x) for x in plan.before]
    for b in plan.blocks:
        lines.append(f"{comment} cycle {b.cycle}: {b.busy} busy")
        lines += [line(x) for x in b.issued]
        lines += [line(x) for x in b.free]
    lines.append(f"{comment} outputs")
    end = ";" if comment == "//" else ""
    lines += [f"{port}[{i}] = {printer.operand(a)}{end}" for port, i, a in plan.kernel.results]
    return lines


def _doc(plan: _Plan, ctx: EmitContext) -> list[str]:
    """What the kernel is, its schedule, and the sequential kernel's documentation
    (its counts under the paper's convention and its arguments)."""
    k, s = plan.kernel, plan.schedule
    ck = CostedKernel(k, PAPER.count(k), CONVENTIONS[ctx.convention].count(k))
    head = [
        f"{k.name} as scheduled on {s.P} processor{'s' if s.P != 1 else ''} "
        f"(Funda & Paul 1988, Sec. 4.3).",
        "",
        f"Schedule: P = {s.P}, {s.cycles} cycles ({s.profile.name} latencies), "
        f"{len(s.slots)} instructions issued, {len(s.free)} free scalings.",
        f"Same arguments and results as {k.name}: one block per cycle, each statement",
        "noting its processor; a free scaling follows the block computing its operand.",
        "",
    ]
    return head + doc_lines(ck, ctx)


def _python_views(plans: Sequence[_Plan], ctx: EmitContext, numba: bool) -> list[ScheduledView]:
    printer = Printer(python_ops(ieee_helpers=not numba))
    return [
        ScheduledView(
            scheduled_name(p.kernel, p.schedule),
            ", ".join(x.name for x in (*p.kernel.inputs, *p.kernel.outputs)),
            _doc(p, ctx),
            _body(p, printer, "{lhs} = {rhs}", "#"),
        )
        for p in plans
    ]


def _c_views(
    plans: Sequence[_Plan], ctx: EmitContext, restrict: str
) -> tuple[list[ScheduledView], list[ScheduledView]]:
    printer = Printer(C_OPS)
    sources, headers = [], []
    for p in plans:
        k = p.kernel
        read = {a.port for ins in k.body for a in ins.args if isinstance(a, Input)}
        read |= {a.port for _, _, a in k.results if isinstance(a, Input)}
        # an input the kernel never reads would trip -Wunused-parameter
        unused = [f"(void){x.name};" for x in k.inputs if x.name not in read]
        name, doc = scheduled_name(k, p.schedule), _doc(p, ctx)
        body = _body(p, printer, "const {kind} {lhs} = {rhs};", "//", unused)
        sources.append(ScheduledView(name, c_params(k, "restrict"), doc, body))
        headers.append(ScheduledView(name, c_params(k, restrict), doc, []))
    return sources, headers


def render_scheduled(
    entries: Sequence[tuple[Kernel, Schedule]], ctx: EmitContext, targets: Sequence[str]
) -> dict[str, str]:
    """The files of the scheduled kernels, paths relative to the output folder.

    Args:
        entries: (kernel, a schedule of it) pairs; one kernel may come with schedules
            on different numbers of processors.
        ctx: the package name and the build's cost convention.
        targets: which of ``python``, ``numba`` and ``c`` to write kernels for (the
            listings and JSON are always written; other names are ignored).

    Raises:
        ScheduleError: a schedule does not run the kernel it is paired with.
        ValueError: two entries have the same kernel and number of processors.
    """
    plans = [_plan(k, s) for k, s in entries]
    names = [scheduled_name(p.kernel, p.schedule) for p in plans]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise ValueError(f"scheduled twice on the same processors: {', '.join(twice)}")
    files: dict[str, str] = {}
    for name, p in zip(names, plans, strict=True):
        files[f"schedules/{name}.txt"] = render_template(
            TEMPLATE_DIR, "listing.txt.jinja", "#", lines=p.schedule.listing().splitlines()
        )
        files[f"schedules/{name}.json"] = p.schedule.to_json() + "\n"
    for target, module in (("python", "scheduled"), ("numba", "scheduled_numba")):
        if target in targets:
            files[f"python/{ctx.package}/{module}.py"] = render_template(
                TEMPLATE_DIR,
                "scheduled.py.jinja",
                "#",
                kernels=_python_views(plans, ctx, numba=target == "numba"),
                numba=target == "numba",
                package=ctx.package,
                module=module,
            )
    if "c" in targets:
        stem = f"{ctx.package}_scheduled"
        restrict = f"{stem.upper()}_RESTRICT"
        sources, headers = _c_views(plans, ctx, restrict)
        view = {
            "stem": stem,
            "guard": f"{stem.upper()}_H",
            "restrict": restrict,
        }
        files[f"c/{stem}.h"] = render_template(
            TEMPLATE_DIR, "scheduled.h.jinja", "//", kernels=headers, **view
        )
        files[f"c/{stem}.c"] = render_template(
            TEMPLATE_DIR, "scheduled.c.jinja", "//", kernels=sources, **view
        )
    return dict(sorted(files.items()))


__all__ = ["ScheduledView", "render_scheduled", "scheduled_name"]
