"""The benchmark's chart: a PNG through matplotlib where installed, else an SVG
written by hand."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

from spatialgen.bench.measure import COLUMNS, Row


def chart_svg(rows: Sequence[Row]) -> str:
    """Bars of ns/element (log scale) per kernel and N, written by hand."""
    series = [c for c in COLUMNS if any(c in r.figures and r.figures[c].samples for r in rows)]
    colours = {"C": "#1f77b4", "numba": "#ff7f0e", "hand C": "#2ca02c", "numpy": "#d62728",
               "scipy": "#9467bd", "floor": "#7f7f7f", "store floor": "#bcbd22"}  # fmt: skip
    values = [r.figures[c].median for r in rows for c in series
              if c in r.figures and r.figures[c].samples]  # fmt: skip
    lo = math.floor(math.log10(max(min(values), 1e-3)))
    hi = math.ceil(math.log10(max(values)))
    bar, gap, left, top, height = 6, 10, 220, 40, 260
    width = left + len(rows) * (len(series) * bar + gap) + 20
    total = top + height + 140
    parts = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{total}"'
             ' font-family="sans-serif" font-size="10">',
             f'<text x="{left}" y="20" font-size="13">ns per element (log scale), float64, '
             'one thread</text>']  # fmt: skip

    def y(v: float) -> float:
        return top + height * (1 - (math.log10(v) - lo) / (hi - lo))

    for e in range(lo, hi + 1):
        parts.append(f'<line x1="{left - 5}" x2="{width}" y1="{y(10**e):.1f}" y2="{y(10**e):.1f}" '
                     'stroke="#ddd"/>')  # fmt: skip
        parts.append(f'<text x="{left - 8}" y="{y(10**e) + 3:.1f}" text-anchor="end">'
                     f'{10**e:g}</text>')  # fmt: skip
    x = left
    for r in rows:
        for c in series:
            if c in r.figures and r.figures[c].samples:
                v = r.figures[c].median
                parts.append(f'<rect x="{x}" y="{y(v):.1f}" width="{bar}" '
                             f'height="{top + height - y(v):.1f}" fill="{colours[c]}">'
                             f"<title>{r.kernel} N={r.n} {c}: {v:.3g} ns</title>"
                             "</rect>")  # fmt: skip
            x += bar
        label = f"{r.kernel} {r.n:g}"
        cx = x - len(series) * bar / 2
        parts.append(f'<text transform="translate({cx:.1f},{top + height + 8}) rotate(60)">'
                     f"{label}</text>")  # fmt: skip
        x += gap
    for i, c in enumerate(series):
        parts.append(
            f'<rect x="{10}" y="{top + 14 * i}" width="10" height="10" '
            f'fill="{colours[c]}"/><text x="24" y="{top + 14 * i + 9}">{c}</text>'
        )
    parts.append("</svg>")
    return "\n".join(parts) + "\n"


def write_chart(rows: Sequence[Row], out: Path) -> Path:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        path = out / "bench.svg"
        path.write_text(chart_svg(rows))
        return path
    series = [c for c in COLUMNS if any(c in r.figures and r.figures[c].samples for r in rows)]
    fig, ax = plt.subplots(figsize=(max(8, len(rows) * 0.5), 5))
    width = 0.8 / len(series)
    for i, c in enumerate(series):
        vals = [r.figures[c].median if c in r.figures and r.figures[c].samples else 0
                for r in rows]  # fmt: skip
        ax.bar([j + i * width for j in range(len(rows))], vals, width, label=c)
    ax.set_yscale("log")
    ax.set_ylabel("ns per element")
    ax.set_xticks([j + 0.4 for j in range(len(rows))])
    ax.set_xticklabels([f"{r.kernel} {r.n:g}" for r in rows], rotation=70, fontsize=7)
    ax.legend()
    fig.tight_layout()
    path = out / "bench.png"
    fig.savefig(path, dpi=110)
    return path
