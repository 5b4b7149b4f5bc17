"""Gantt charts of schedules: processors as rows, cycles as columns.

    Schedule + Kernel --chart()--> Chart(boxes, critical path)
                          |-- gantt_svg()    SVG text, no dependencies
                          '-- write_plot()   .svg, or .png through matplotlib

Every issued instruction is a box in its processor's row and its issue cycle's
column, labelled with its short text (``t5=t1*t3``); an instruction whose
latency is more than one cycle trails a dashed line to the cycle its result is
ready in (the processor is pipelined: it issues again in the next cycle). The instructions
of one longest dependency path of the DAG (latency-weighted, as in
:attr:`spatialgen.schedule.Dag.critical_path`) are outlined in red. Free
scalings take no slot and are not drawn; they are folded into the operands.
"""

from __future__ import annotations

import importlib.util
from dataclasses import dataclass
from pathlib import Path
from xml.sax.saxutils import escape

from spatialgen.errors import UserError
from spatialgen.ir import Kernel
from spatialgen.schedule import Dag, Schedule, dag, free_aliases, instr_text, validate

CRITICAL = "#d62728"
FILL = "#dbe8f6"
EDGE = "#4a6d8c"
SUFFIXES = (".svg", ".png")


class PlotError(UserError):
    """A plot that cannot be written: an unknown suffix, or no matplotlib for a .png."""


@dataclass(frozen=True)
class Box:
    """One issued instruction as drawn."""

    processor: int
    cycle: int
    span: int  # cycles until its result is ready (its latency)
    label: str  # t5=t1*t3, at most LABEL characters
    text: str  # t5 = t1 * t3
    critical: bool


@dataclass(frozen=True)
class Chart:
    """What both renderers draw."""

    title: str
    subtitle: str
    processors: int
    cycles: int
    boxes: tuple[Box, ...]


def critical_path(d: Dag) -> list[int]:
    """The nodes of one longest latency-weighted dependency path, first to last.

    It starts at the source with the longest tail and always steps to the first
    successor (in program order) that keeps the path longest, so it is deterministic.

    Args:
        d: the kernel's DAG.
    """
    sources = [i for i in range(d.work) if not d.preds[i]]
    if not sources:
        return []
    node = max(sources, key=lambda i: (d.tail[i], -i))
    path = [node]
    while d.succs[node]:
        rest = d.tail[node] - d.latency[node]
        node = min(s for s in d.succs[node] if d.tail[s] == rest)
        path.append(node)
    return path


LABEL = 24  # longest label drawn; longer ones are cut (the tooltip keeps the whole text)


def _short(text: str) -> str:
    """``t5 = t1 * t3`` as ``t5=t1*t3``, cut to :data:`LABEL` characters."""
    short = text.replace(" ", "")
    return short if len(short) <= LABEL else short[: LABEL - 1] + "\u2026"


def chart(schedule: Schedule, kernel: Kernel) -> Chart:
    """The boxes of a schedule, the critical path marked.

    Args:
        schedule: a schedule of ``kernel``.
        kernel: the kernel.

    Raises:
        ScheduleError: the schedule does not run the kernel.
    """
    validate(schedule, kernel)
    d = dag(kernel, schedule.profile)
    alias = free_aliases(kernel)
    node = {ins: i for i, ins in enumerate(d.instrs)}
    on_path = set(critical_path(d))
    boxes = []
    for s in sorted(schedule.slots, key=lambda s: (s.cycle, s.processor)):
        i = node[s.instr]
        text = instr_text(s.instr, alias)
        boxes.append(Box(s.processor, s.cycle, d.latency[i], _short(text), text, i in on_path))
    return Chart(
        f"{kernel.name}: {schedule.P} processor{'s' if schedule.P != 1 else ''}, "
        f"{schedule.cycles} cycles",
        f"{schedule.profile.name} latencies; {len(boxes)} instructions, "
        f"{len(schedule.free)} free scalings (not drawn); red: a critical path "
        f"of {d.critical_path} cycles",
        schedule.P,
        schedule.cycles,
        tuple(boxes),
    )


# ---- SVG ------------------------------------------------------------------------------------

_CHAR = 6.2  # width of one character of the 10 px monospace labels, in px
_ROW = 28
_LEFT, _TOP, _RIGHT, _BOTTOM = 56, 58, 16, 44


def gantt_svg(schedule: Schedule, kernel: Kernel) -> str:
    """The schedule as an SVG Gantt chart (pure text, deterministic).

    Each slot is a ``<rect class="slot">`` (``class="slot critical"`` on the
    critical path, outlined in red) with its label and a tooltip.

    Args:
        schedule: a schedule of ``kernel``.
        kernel: the kernel.

    Raises:
        ScheduleError: the schedule does not run the kernel.
    """
    c = chart(schedule, kernel)
    # one column fits the longest label of a box one cycle wide
    col = max([56.0] + [_CHAR * len(b.label) + 10 for b in c.boxes])
    columns = max(c.cycles, 1)
    width = round(_LEFT + col * columns + _RIGHT)
    height = _TOP + _ROW * c.processors + _BOTTOM
    plot_w, plot_h = col * columns, _ROW * c.processors
    out = [
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" '
        f'viewBox="0 0 {width} {height}" font-family="sans-serif">',
        f"<title>{escape(c.title)}</title>",
        f'<rect x="0" y="0" width="{width}" height="{height}" fill="white"/>',
        f'<text x="{_LEFT}" y="20" font-size="14" font-weight="bold">{escape(c.title)}</text>',
        f'<text x="{_LEFT}" y="36" font-size="10" fill="#555">{escape(c.subtitle)}</text>',
        '<g class="grid" stroke="#ddd" stroke-width="1">',
    ]
    for k in range(columns + 1):
        x = _LEFT + k * col
        out.append(f'<line x1="{x:.1f}" y1="{_TOP}" x2="{x:.1f}" y2="{_TOP + plot_h}"/>')
    for r in range(c.processors + 1):
        y = _TOP + r * _ROW
        out.append(f'<line x1="{_LEFT}" y1="{y}" x2="{_LEFT + plot_w:.1f}" y2="{y}"/>')
    out.append("</g>")
    out.append('<g class="axes" font-size="10" fill="#333">')
    for k in range(1, c.cycles + 1):
        x = _LEFT + (k - 0.5) * col
        out.append(f'<text x="{x:.1f}" y="{_TOP + plot_h + 14}" text-anchor="middle">{k}</text>')
    for p in range(1, c.processors + 1):
        row = _TOP + (p - 0.5) * _ROW + 3.5
        out.append(f'<text x="{_LEFT - 8}" y="{row:.1f}" text-anchor="end">P{p}</text>')
    out.append(
        f'<text x="{_LEFT + plot_w / 2:.1f}" y="{_TOP + plot_h + 32}" '
        f'text-anchor="middle" font-size="12">cycle</text>'
    )
    mid = _TOP + plot_h / 2
    out.append(
        f'<text x="14" y="{mid:.1f}" text-anchor="middle" font-size="12" '
        f'transform="rotate(-90 14 {mid:.1f})">processor</text>'
    )
    out.append("</g>")
    out.append('<g class="slots" font-family="monospace" font-size="10">')
    for b in c.boxes:
        x = _LEFT + (b.cycle - 1) * col + 2
        y = _TOP + (b.processor - 1) * _ROW + 3
        w, h = col - 4, _ROW - 6
        stroke = (
            f'stroke="{CRITICAL}" stroke-width="2.5"'
            if b.critical
            else f'stroke="{EDGE}" stroke-width="1"'
        )
        out += [
            '<g class="instr">',
            f"<title>{escape(b.text)} (P{b.processor}, cycle {b.cycle})</title>",
            f'<rect class="slot{" critical" if b.critical else ""}" x="{x:.1f}" y="{y}" '
            f'width="{w:.1f}" height="{h}" rx="3" fill="{FILL}" {stroke}/>',
            f'<text x="{x + w / 2:.1f}" y="{y + h / 2 + 3.5:.1f}" text-anchor="middle">'
            f"{escape(b.label)}</text>",
        ]
        if b.span > 1:  # the result is ready b.span - 1 cycles after this one
            out.append(
                f'<line class="latency" x1="{x + w:.1f}" y1="{y + h - 2}" '
                f'x2="{x + b.span * col - 4:.1f}" y2="{y + h - 2}" stroke="{EDGE}" '
                f'stroke-dasharray="4 3"/>'
            )
        out.append("</g>")
    out.append("</g>")
    out.append("</svg>")
    return "\n".join(out) + "\n"


# ---- files ----------------------------------------------------------------------------------


def write_plot(schedule: Schedule, kernel: Kernel, path: Path) -> None:
    """Write the Gantt chart to ``path``: ``.svg`` as text, ``.png`` through matplotlib.

    Args:
        schedule: a schedule of ``kernel``.
        kernel: the kernel.
        path: the file to write; its suffix chooses the format.

    Raises:
        PlotError: the suffix is neither .svg nor .png, or a .png is asked for and
            matplotlib is not installed.
        ScheduleError: the schedule does not run the kernel.
    """
    path = Path(path)
    check_plot_path(path)
    if path.suffix.lower() == ".svg":
        path.write_text(gantt_svg(schedule, kernel), encoding="utf-8")
    else:
        _write_png(chart(schedule, kernel), path)


def check_plot_path(path: Path) -> None:
    """Can a chart be written to ``path``'s format here? Checked before any work.

    Raises:
        PlotError: the suffix is neither .svg nor .png, or .png without matplotlib.
    """
    suffix = path.suffix.lower()
    if suffix not in SUFFIXES:
        raise PlotError(
            f"cannot write a plot to {path.name}: the formats are {' and '.join(SUFFIXES)}"
        )
    if suffix == ".png" and not _has_matplotlib():
        raise PlotError(
            f"writing {path.name} needs matplotlib (pip install matplotlib); or write a .svg"
        )


def _has_matplotlib() -> bool:
    return importlib.util.find_spec("matplotlib") is not None


def _write_png(c: Chart, path: Path) -> None:
    """The same chart through matplotlib's Agg canvas (no pyplot, no global backend)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Rectangle

    longest = max([8] + [len(b.label) for b in c.boxes])
    columns = max(c.cycles, 1)
    fig = Figure(figsize=(max(4.0, 1.0 + columns * longest * 0.075), 1.6 + 0.4 * c.processors))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    for b in c.boxes:
        ax.add_patch(
            Rectangle(
                (b.cycle - 0.5 + 0.04, b.processor - 0.4),
                0.92,
                0.8,
                facecolor=FILL,
                edgecolor=CRITICAL if b.critical else EDGE,
                linewidth=2.0 if b.critical else 0.8,
            )
        )
        if b.span > 1:  # the latency, to the cycle the result is ready in
            ax.plot(
                [b.cycle + 0.46, b.cycle + b.span - 0.54], [b.processor + 0.32] * 2,
                color=EDGE, linestyle="--", linewidth=0.8,
            )  # fmt: skip
        ax.text(
            b.cycle, b.processor, b.label, ha="center", va="center",
            fontsize=7, family="monospace",
        )  # fmt: skip
    ax.set_xlim(0.5, columns + 0.5)
    ax.set_ylim(c.processors + 0.5, 0.5)  # P1 on top, as in the SVG
    ax.set_xticks(range(1, c.cycles + 1))
    ax.set_yticks(range(1, c.processors + 1), [f"P{p}" for p in range(1, c.processors + 1)])
    ax.set_xlabel("cycle")
    ax.set_ylabel("processor")
    ax.set_title(f"{c.title}\n{c.subtitle}", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, format="png", dpi=100)


__all__ = ["Box", "Chart", "PlotError", "chart", "critical_path", "gantt_svg", "write_plot"]
