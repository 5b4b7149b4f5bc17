"""Gantt charts of schedules: processors as rows, cycles as columns.

    Schedule + Kernel --chart()--> Chart(boxes, critical path)
                          '--> drawing: the layout, in pixels, shared by both renderers
                                |-- gantt_svg()     SVG text, no dependencies
                                '-- gantt_figure()  a matplotlib Figure (write_plot: .png)

Every issued instruction is a box in its processor's row and its issue cycle's
column, labelled with its short text (``t5=t1*t3``); an instruction whose
latency is more than one cycle trails a dashed line to the cycle its result is
ready in (the processor is pipelined: it issues again in the next cycle). The instructions
of one longest dependency path of the DAG (latency-weighted, as in
:attr:`spatialgen.schedule.Dag.critical_path`) are outlined in red. Free
scalings take no slot and are not drawn; they are folded into the operands.

A long schedule wraps: its cycles are laid out in bands (rows of time) so that the
chart is at most :data:`MAX_WIDTH` pixels wide; when the bands would make it taller
than :data:`MAX_HEIGHT`, the columns narrow instead and the labels that no longer fit
their boxes are abbreviated or left out (every box keeps its whole text as a tooltip
in the SVG). Text widths are estimated conservatively, so no text leaves the canvas.
"""

from __future__ import annotations

import importlib.util
import itertools
import math
import os
import textwrap
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING
from xml.sax.saxutils import escape

from spatialgen.errors import UserError
from spatialgen.ir import Kernel
from spatialgen.schedule import Dag, Schedule, dag, free_aliases, instr_text, validate

if TYPE_CHECKING:
    from matplotlib.figure import Figure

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


# ---- layout ---------------------------------------------------------------------------------

MAX_WIDTH = 2200  # px: a longer schedule wraps its cycles into bands
MAX_HEIGHT = 2400  # px: past this many bands the columns narrow instead
# A character's width over the font size, on the safe side: DejaVu Sans, a wide
# sans-serif (and matplotlib's), measures 0.49-0.64 regular and 0.55-0.70 bold on
# words and digits; its monospace 0.60.
SANS, BOLD, MONO = 0.65, 0.72, 0.62
_ROW = 28  # px per processor
_GAP = 26  # px between bands: room for the band's cycle numbers
_LEFT, _RIGHT, _BOTTOM = 56, 16, 44
_MIN_COL = 56  # px: the narrowest column, unless the chart would be too tall
_LABEL_SIZE = 10  # px, the slots' labels and the axes' numbers


def text_width(text: str, size: float, factor: float = SANS) -> float:
    """A safe estimate of ``text``'s width in px at ``size`` px (``factor``: SANS, BOLD, MONO)."""
    return factor * size * len(text)


@dataclass(frozen=True)
class _Text:
    x: float
    y: float  # the baseline
    text: str
    size: float  # px
    anchor: str = "start"  # SVG's text-anchor: start, middle or end
    bold: bool = False
    mono: bool = False
    fill: str = "#333"
    vertical: bool = False  # turned a quarter anticlockwise about (x, y)


@dataclass(frozen=True)
class _Rect:
    x: float
    y: float
    w: float
    h: float
    critical: bool


@dataclass(frozen=True)
class _Line:
    x1: float
    y1: float
    x2: float
    y2: float
    latency: bool  # a latency's dashed line, else a grid line


@dataclass(frozen=True)
class _Slot:
    """One instruction: its box, its label (if it fits) and latency lines, and a tooltip."""

    tooltip: str
    items: tuple[_Rect | _Text | _Line, ...]


_Item = _Text | _Rect | _Line | _Slot


@dataclass(frozen=True)
class _Drawing:
    width: int
    height: int
    title: str
    items: tuple[_Item, ...]


def _fit(label: str, chars: int) -> str:
    """``label`` in at most ``chars`` characters: cut with an ellipsis, or nothing if
    too little of it would be left to read."""
    if len(label) <= chars:
        return label
    return label[: chars - 1] + "\u2026" if chars >= 4 else ""


def _tick_step(col: float, cycles: int) -> int:
    """The fewest cycles (1, 2, 5, 10, 20, ...) between cycle numbers that do not collide."""
    need = text_width(str(cycles), _LABEL_SIZE) + 6
    steps = (m * 10**e for e in itertools.count() for m in (1, 2, 5))
    return next(s for s in steps if s * col >= need)


def _drawing(c: Chart) -> _Drawing:
    """Where everything goes, in px; the same for the SVG and the PNG."""
    room = MAX_WIDTH - _LEFT - _RIGHT
    title = textwrap.wrap(c.title, int(room // (BOLD * 14)))
    subtitle = textwrap.wrap(c.subtitle, int(room // (SANS * 10)))
    head = [_Text(_LEFT, 20 + 17 * i, t, 14, bold=True, fill="#000") for i, t in enumerate(title)]
    below = head[-1].y + 16
    head += [_Text(_LEFT, below + 13 * i, t, 10, fill="#555") for i, t in enumerate(subtitle)]
    top = head[-1].y + 22
    cycles = max(c.cycles, 1)
    full = max([_MIN_COL] + [text_width(b.label, _LABEL_SIZE, MONO) + 10 for b in c.boxes])
    band_h = _ROW * c.processors + _GAP
    fit_height = max(1, (MAX_HEIGHT - top - _BOTTOM + _GAP) // band_h)
    bands = min(math.ceil(cycles * full / room), fit_height, cycles)
    per_band = math.ceil(cycles / bands)
    bands = math.ceil(cycles / per_band)  # no empty band at the end
    col = min(full, room / per_band)
    step = _tick_step(col, cycles)
    plot_w = per_band * col
    head_w = [text_width(t.text, t.size, BOLD if t.bold else SANS) for t in head]
    width = math.ceil(min(MAX_WIDTH, _LEFT + max([plot_w, *head_w]) + _RIGHT))
    bottom = top + bands * band_h - _GAP  # of the last band's rows
    height = math.ceil(bottom + _BOTTOM)

    items: list[_Item] = [
        *head,
        _Text(_LEFT + plot_w / 2, bottom + 32, "cycle", 12, "middle"),
        _Text(14, (top + bottom) / 2, "processor", 12, "middle", vertical=True),
    ]
    rows_h = _ROW * c.processors
    for band in range(bands):
        y0, first = top + band * band_h, band * per_band + 1
        n = min(cycles - first + 1, per_band)
        for j in range(n + 1):
            if (first - 1 + j) % step == 0 or j == n:
                x = _LEFT + j * col
                items.append(_Line(x, y0, x, y0 + rows_h, False))
        for r in range(c.processors + 1):
            items.append(_Line(_LEFT, y0 + r * _ROW, _LEFT + n * col, y0 + r * _ROW, False))
        for k in range(first, first + n):
            if k % step == 0:
                x = _LEFT + (k - first + 0.5) * col
                items.append(_Text(x, y0 + rows_h + 14, str(k), _LABEL_SIZE, "middle"))
        for p in range(1, c.processors + 1):
            items.append(_Text(_LEFT - 8, y0 + (p - 0.5) * _ROW + 3.5, f"P{p}", _LABEL_SIZE, "end"))

    pad = min(2.0, col / 8)
    w, h = col - 2 * pad, _ROW - 6
    chars = int((w - 4) // (MONO * _LABEL_SIZE))
    for b in c.boxes:
        band, j = divmod(b.cycle - 1, per_band)
        x = _LEFT + j * col + pad
        y = top + band * band_h + (b.processor - 1) * _ROW + 3
        slot: list[_Rect | _Text | _Line] = [_Rect(x, y, w, h, b.critical)]
        if label := _fit(b.label, chars):
            slot.append(_Text(x + w / 2, y + h / 2 + 3.5, label, _LABEL_SIZE, "middle",
                              mono=True, fill="#000"))  # fmt: skip
        if b.span > 1:  # the latency: from the box's end to the end of the cycle the
            # result is ready in (u: cycles from the start), continued into the next bands
            u0, u1 = b.cycle - pad / col, b.cycle - 1 + b.span - pad / col
            for seg in range(int(u0 // per_band), int(u1 // per_band) + 1):
                a, e = max(u0, seg * per_band), min(u1, (seg + 1) * per_band)
                ys = top + seg * band_h + (b.processor - 1) * _ROW + 3 + h - 2
                x1, x2 = (_LEFT + (u - seg * per_band) * col for u in (a, e))
                slot.append(_Line(x1, ys, x2, ys, True))
        items.append(_Slot(f"{b.text} (P{b.processor}, cycle {b.cycle})", tuple(slot)))
    return _Drawing(width, height, c.title, tuple(items))


# ---- SVG ------------------------------------------------------------------------------------


def _svg(item: _Item) -> list[str]:
    if isinstance(item, _Slot):
        return [
            '<g class="instr">',
            f"<title>{escape(item.tooltip)}</title>",
            *(line for sub in item.items for line in _svg(sub)),
            "</g>",
        ]
    if isinstance(item, _Rect):
        stroke = (f'stroke="{CRITICAL}" stroke-width="2.5"' if item.critical
                  else f'stroke="{EDGE}" stroke-width="1"')  # fmt: skip
        return [
            f'<rect class="slot{" critical" if item.critical else ""}" x="{item.x:.1f}" '
            f'y="{item.y:.1f}" width="{item.w:.1f}" height="{item.h}" rx="3" fill="{FILL}" '
            f"{stroke}/>"
        ]
    if isinstance(item, _Line):
        style = (f'class="latency" stroke="{EDGE}" stroke-dasharray="4 3"' if item.latency
                 else 'stroke="#ddd"')  # fmt: skip
        return [
            f'<line {style} x1="{item.x1:.1f}" y1="{item.y1:.1f}" x2="{item.x2:.1f}" '
            f'y2="{item.y2:.1f}"/>'
        ]
    attrs = f'x="{item.x:.1f}" y="{item.y:.1f}" font-size="{item.size:g}" fill="{item.fill}"'
    if item.anchor != "start":
        attrs += f' text-anchor="{item.anchor}"'
    if item.bold:
        attrs += ' font-weight="bold"'
    if item.mono:
        attrs += ' font-family="monospace"'
    if item.vertical:
        attrs += f' transform="rotate(-90 {item.x:.1f} {item.y:.1f})"'
    return [f"<text {attrs}>{escape(item.text)}</text>"]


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
    d = _drawing(chart(schedule, kernel))
    out = [
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{d.width}" height="{d.height}" '
        f'viewBox="0 0 {d.width} {d.height}" font-family="sans-serif">',
        f"<title>{escape(d.title)}</title>",
        f'<rect x="0" y="0" width="{d.width}" height="{d.height}" fill="white"/>',
        *(line for item in d.items for line in _svg(item)),
        "</svg>",
    ]
    return "\n".join(out) + "\n"


# ---- PNG ------------------------------------------------------------------------------------

DPI = 100  # so that the PNG has the SVG's size in pixels
_PT = 72 / DPI  # points per pixel


def gantt_figure(schedule: Schedule, kernel: Kernel) -> Figure:
    """The same drawing as a matplotlib Figure on the Agg canvas (no pyplot, no global
    backend), one axes over the whole figure in the SVG's pixel coordinates.

    Raises:
        ScheduleError: the schedule does not run the kernel.
        ImportError: matplotlib is not installed.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D
    from matplotlib.patches import Rectangle

    d = _drawing(chart(schedule, kernel))
    fig = Figure(figsize=(d.width / DPI, d.height / DPI), dpi=DPI, facecolor="white")
    FigureCanvasAgg(fig)
    ax = fig.add_axes((0, 0, 1, 1))
    ax.set_xlim(0, d.width)
    ax.set_ylim(d.height, 0)  # y down, as in the SVG
    ax.set_axis_off()
    ha = {"start": "left", "middle": "center", "end": "right"}
    for item in (s for i in d.items for s in (i.items if isinstance(i, _Slot) else (i,))):
        if isinstance(item, _Rect):
            ax.add_patch(Rectangle(
                (item.x, item.y), item.w, item.h, facecolor=FILL,
                edgecolor=CRITICAL if item.critical else EDGE,
                linewidth=(2.5 if item.critical else 1.0) * _PT,
            ))  # fmt: skip
        elif isinstance(item, _Line):
            ax.add_line(Line2D(
                [item.x1, item.x2], [item.y1, item.y2], linewidth=_PT,
                color=EDGE if item.latency else "#dddddd",
                linestyle="--" if item.latency else "-",
            ))  # fmt: skip
        else:
            ax.text(
                item.x, item.y, item.text, fontsize=item.size * _PT, ha=ha[item.anchor],
                va="baseline", color=item.fill, family="monospace" if item.mono else "sans-serif",
                weight="bold" if item.bold else "normal", rotation=90 if item.vertical else 0,
                rotation_mode="anchor",
            )  # fmt: skip
    return fig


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
        # no Software entry: the same schedule gives the same bytes on any matplotlib
        gantt_figure(schedule, kernel).savefig(
            path, format="png", dpi=DPI, metadata={"Software": None}
        )


def check_plot_path(path: Path) -> None:
    """Can a chart be written to ``path``'s format here? Checked before any work.

    Raises:
        PlotError: the suffix is neither .svg nor .png, .png without matplotlib, or
            the file cannot be written there (no such folder, a folder or a file
            that is not writable).
    """
    if path.is_dir():
        raise PlotError(f"cannot write a plot to {path}: it is a folder; give a file")
    if not path.parent.is_dir():
        raise PlotError(f"cannot write a plot to {path}: there is no folder {path.parent}")
    if not os.access(path if path.exists() else path.parent, os.W_OK):
        what = "the file" if path.exists() else f"the folder {path.parent}"
        raise PlotError(f"cannot write a plot to {path}: {what} is not writable")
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


__all__ = [
    "MAX_HEIGHT",
    "MAX_WIDTH",
    "Box",
    "Chart",
    "PlotError",
    "chart",
    "critical_path",
    "gantt_figure",
    "gantt_svg",
    "text_width",
    "write_plot",
]
