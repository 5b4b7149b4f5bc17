"""The benchmark's report in markdown: a table per N, "one transform, N points",
the batched forms in float64 and float32, and the HT/QV time ratios beside the
predicted ones (the paper's operation-count ratios, and the emitted program's
cycles under llvm-mca and a port model)."""

from __future__ import annotations

import itertools
import math
import statistics
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from spatialgen.bench.measure import BROADCAST_COLUMNS, COLUMNS, FORM_COLUMNS, NOISY, Row
from spatialgen.bench.predict import Predictions
from spatialgen.cost import Counts

# The operations of the paper's comparison: (label, HT kernel, QV kernel, summary key)
PAIRS = (
    ("apply", "ht_apply", "qv_apply", ("spatial_transform", False)),
    ("compose", "ht_compose", "qv_compose", ("composition", False)),
    ("inverse", "ht_inverse", "qv_inverse", ("inverse", False)),
    ("apply, normalized", "ht_apply_normalized", "qv_apply_normalized",
     ("spatial_transform", True)),
    ("compose, normalized", "ht_compose_normalized", "qv_compose_normalized",
     ("composition", True)),
    ("inverse, normalized", "ht_inverse_normalized", "qv_inverse_normalized",
     ("inverse", True)),
)  # fmt: skip


def _fmt(x: float) -> str:
    return "-" if not math.isfinite(x) else f"{x:.2f}"


def table_markdown(rows: Sequence[Row], title: str, counts: Mapping[str, Counts] | None = None
                   ) -> str:  # fmt: skip
    """The main table at one N: every implementation's time, and their ratios; each
    kernel's operation count (paper convention) beside them, where ``counts`` has it."""
    counts = counts or {}
    head = ["kernel", "ops", "N", "B/elem", *(f"{c} ns" for c in COLUMNS),
            "C/floor", "numba/floor", "C/store floor", "numba/store floor", "C/hand", "C/Eigen",
            "numba/C", "numpy/C", "numpy/numba"]  # fmt: skip
    lines = [f"### {title}", "", "| " + " | ".join(head) + " |",
             "|" + "---|" * len(head)]  # fmt: skip
    for r in rows:
        count = counts[r.kernel].summary() if r.kernel in counts else "-"
        cells = [f"`{r.kernel}`", count, f"{r.n:,}", str(r.bytes_per_element)]
        cells += [r.figures[c].text() if c in r.figures else "-" for c in COLUMNS]
        cells += [_fmt(r.ratio("C", "floor")), _fmt(r.ratio("numba", "floor")),
                  _fmt(r.ratio("C", "store floor")), _fmt(r.ratio("numba", "store floor")),
                  _fmt(r.ratio("C", "hand C")), _fmt(r.ratio("C", "Eigen")),
                  _fmt(r.ratio("numba", "C")),
                  _fmt(r.ratio("numpy", "C")), _fmt(r.ratio("numpy", "numba"))]  # fmt: skip
        lines.append("| " + " | ".join(cells) + " |")
    lines.append("")
    lines.append(f"`~`: samples spread by more than {NOISY:.0%} (interquartile range / median). "
                 "A ratio is the median of the ratios within a round of samples.")  # fmt: skip
    winners = sorted({(r.kernel, c, lab) for r in rows for c, lab in r.labels.items()})
    if winners:
        lines.append("")
        lines.append(
            "Baselines measured (the fastest variant on a trial run): "
            + "; ".join(f"`{k}` {c}: {lab}" for k, c, lab in winners)
            + "."
        )
    return "\n".join(lines) + "\n"


def broadcast_table_markdown(rows: Sequence[Row]) -> str:
    """The table of one transform applied to N points: T broadcast (stride 0)
    against loops that turn it into a 3x3 matrix once, ratios of one run."""
    head = ["kernel", "N", *(f"{'hand matrix' if c == 'hand C' else c} ns"
                             for c in BROADCAST_COLUMNS),
            "C/hand", "C via HT/hand", "Eigen/hand", "C/floor"]  # fmt: skip
    lines = ["### One transform, N points (T broadcast)", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]  # fmt: skip
    for r in rows:
        cells = [f"`{r.kernel}`", f"{r.n:,}"]
        cells += [r.figures[c].text() if c in r.figures else "-" for c in BROADCAST_COLUMNS]
        cells += [_fmt(r.ratio("C", "hand C")), _fmt(r.ratio("C via HT", "hand C")),
                  _fmt(r.ratio("Eigen", "hand C")), _fmt(r.ratio("C", "floor"))]  # fmt: skip
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "C: the batch kernel called with T's stride 0 (what depends on T alone is "
              "computed once); C via HT: `ht_from_qv` once, then `ht_apply_batch` with the HT "
              "broadcast; hand matrix and Eigen: T turned into a 3x3 matrix once, then "
              "`R v + p` per point; numpy: the same with `einsum` (one thread). A ratio (the "
              "median of one round's ratios) at or below 1 meets the hand-written matrix "
              "loop."]  # fmt: skip
    return "\n".join(lines) + "\n"


def forms_table_markdown(rows: Sequence[Row]) -> str:
    """The table of each kernel's batched forms, float64 and float32, timed in the
    same rounds: what float32 and the structure-of-arrays layout buy, in C and Numba."""
    head = ["kernel", "N", *(f"{c} ns" for c in FORM_COLUMNS), "C f64/f32", "C soa f64/f32",
            "C batch/soa", "numba f64/f32", "numba/C", "numba soa/C soa", "C soa/floor",
            "C soa f32/floor f32"]  # fmt: skip
    lines = ["### Batched forms, float64 and float32", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]  # fmt: skip
    for r in rows:
        cells = [f"`{r.kernel}`", f"{r.n:,}"]
        cells += [r.figures[c].text() if c in r.figures else "-" for c in FORM_COLUMNS]
        cells += [_fmt(r.ratio("C", "C f32")), _fmt(r.ratio("C soa", "C soa f32")),
                  _fmt(r.ratio("C", "C soa")), _fmt(r.ratio("numba", "numba f32")),
                  _fmt(r.ratio("numba", "C")), _fmt(r.ratio("numba soa", "C soa")),
                  _fmt(r.ratio("C soa", "floor")),
                  _fmt(r.ratio("C soa f32", "floor f32"))]  # fmt: skip
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "C: `k_batch` (`_f32`) on `(N, size)` arrays; C soa: `k_soa` (`_f32`) on "
              "their component-major transposes `(size, N)`; numba: the gufunc `k` with "
              "`out=` on the same arrays (float32 arrays take its float32 loop); numba soa: "
              "`k_soa`. The same values in every form. f64/f32 above 1: float32 is that many "
              "times faster; batch/soa above 1: the structure-of-arrays form is. floor: memcpy "
              "of the same bytes (float64's, float32's), the main table's floor: a form near "
              "1.0x of it moves its bytes about as fast as memcpy does."]  # fmt: skip
    return "\n".join(lines) + "\n"


def paper_ratio(key: tuple[str, bool]) -> float:
    """The paper's HT/QV ratio of operation counts (mul + add + sqrt) for a summary row."""
    from spatialgen.paper import paper_tables

    for row in paper_tables()["summary"]:
        if (row["operation"], row["normalized"]) == key:
            ops = lambda f: f["mul"] + f["add"] + f["sqrt"]  # noqa: E731
            return ops(row["ht"]) / ops(row["qv"])
    return math.nan


# The predictors of the HT/QV table: (column, Predictions model; None for the paper's counts)
PREDICTORS = (("paper HT/QV ops", None), ("llvm-mca HT/QV", "mca"), ("port model HT/QV", "ports"))


@dataclass(frozen=True)
class Fit:
    """How well predicted ratios match measured ones, over the pairs where both exist:
    the geometric mean of max(p/m, m/p), the pairs whose faster side (HT or QV) is
    predicted, and the orderings of two pairs (which favours HT more) predicted."""

    error: float
    sides: int
    orders: int
    pairs: int

    def text(self) -> str:
        if self.pairs == 0:
            return "nothing to compare"
        orderings = self.pairs * (self.pairs - 1) // 2
        return (f"off by x{self.error:.2f} on average, the faster side of {self.sides} of "
                f"{self.pairs} pairs, {self.orders} of {orderings} orderings")  # fmt: skip


def fit(predicted: Sequence[float], measured: Sequence[float]) -> Fit:
    """The :class:`Fit` of ``predicted`` to ``measured`` ratios (nan pairs left out)."""
    both = [(math.log(p), math.log(m)) for p, m in zip(predicted, measured, strict=True)
            if math.isfinite(p) and math.isfinite(m) and p > 0 and m > 0]  # fmt: skip
    if not both:
        return Fit(math.nan, 0, 0, 0)
    error = math.exp(statistics.fmean(abs(p - m) for p, m in both))
    sides = sum((p > 0) == (m > 0) for p, m in both)
    orders = sum((p1 - p2) * (m1 - m2) > 0 for (p1, m1), (p2, m2) in
                 itertools.combinations(both, 2))  # fmt: skip
    return Fit(error, sides, orders, len(both))


def _measured(by: dict[tuple[str, int], Row], ht: str, qv: str, n: int, impl: str) -> float:
    a, b = by.get((ht, n)), by.get((qv, n))
    if a is None or b is None or impl not in a.figures or impl not in b.figures:
        return math.nan
    return a.figures[impl].median / b.figures[impl].median


def _predicted(predictions: Predictions | None, model: str | None, ht: str, qv: str,
               key: tuple[str, bool]) -> float:  # fmt: skip
    if model is None:
        return paper_ratio(key)
    return math.nan if predictions is None else predictions.ratio(model, ht, qv)


def htqv_markdown(
    rows: Sequence[Row], predictions: Predictions | None = None, pairs: Sequence[Row] = ()
) -> str:
    """The HT/QV time ratios measured, beside those predicted: the paper's counts,
    and the emitted program's cycles (llvm-mca, the port model; ``-`` without
    ``predictions``), with how well each predicts the C ratio in cache (the
    smallest N; from ``pairs``, the kernels timed interleaved, where given), and
    the predicted cycles per element of each kernel."""
    by = {(r.kernel, r.n): r for r in rows}
    ns = sorted({r.n for r in rows})
    interleaved = {r.kernel: r.ratio("HT", "QV") for r in pairs}
    pair_n = pairs[0].n if pairs else None
    head = ["operation", *(c for c, _ in PREDICTORS)]
    head += [f"C interleaved N={pair_n:,}"] if pairs else []
    head += [f"{impl} N={n:,}" for n in ns for impl in ("C", "numba")]
    lines = ["### HT/QV: measured time ratio beside the predicted ones", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]  # fmt: skip
    measured = []
    for label, ht, qv, key in PAIRS:
        cells = [label] + [_fmt(_predicted(predictions, m, ht, qv, key)) for _, m in PREDICTORS]
        paired = interleaved.get(f"{ht}/{qv}", math.nan)
        cells += [_fmt(paired)] if pairs else []
        cells += [_fmt(_measured(by, ht, qv, n, impl)) for n in ns for impl in ("C", "numba")]
        lines.append("| " + " | ".join(cells) + " |")
        in_cache = _measured(by, ht, qv, ns[0], "C") if ns else math.nan
        measured.append(paired if math.isfinite(paired) else in_cache)
    lines.append("")
    lines.append("Operation counts are mul + add + sqrt of the paper's Sec. 4.4 table; a ratio "
                 "above 1 favours QV. llvm-mca and the port model predict each kernel's cycles "
                 "per element from the loops of its compiled `_batch` (gcc with the bench's "
                 "flags, `-S`), each loop weighted by its iterations per element in a call on "
                 "the bench's operands (`spatialgen/bench/predict.py`). C interleaved: the two "
                 "C kernels timed in the same rounds, the median of the rounds' ratios; the "
                 "C N= columns divide medians measured apart.")  # fmt: skip
    if ns:
        what = f"C interleaved ratio at N = {pair_n:,}" if pairs else f"C ratio at N = {ns[0]:,}"
        lines += ["", f"How well each predicts the measured {what}:", ""]
        for column, model in PREDICTORS:
            predicted = [_predicted(predictions, model, ht, qv, key) for _, ht, qv, key in PAIRS]
            lines.append(f"- {column}: {fit(predicted, measured).text()}")
    lines.append("")
    if predictions is None:
        lines.append("No prediction was made (no pair of kernels measured).")
    else:
        lines.append(f"Prediction: {predictions.note}; made in {predictions.seconds:.1f} s.")
        if predictions.kernels:
            lines += ["", _predicted_markdown(predictions, by)]
    return "\n".join(lines) + "\n"


def spec_pairs_markdown(rows: Sequence[Row], pairs: Sequence[Row], counts: Mapping[str, Counts],
                        predictions: Predictions | None = None) -> str:  # fmt: skip
    """A spec's HT/QV pairs (``ht_<x>`` beside ``qv_<x>``): their counts, the ratio
    of the counts' totals and the ratios llvm-mca and the port model predict from
    the compiled loops, beside the measured time ratios (the two C kernels
    interleaved, and each N's medians); a line saying how to get one where there is
    no pair."""
    if not pairs:
        return ("### HT/QV\n\nNo pair to compare: name an HT operation `ht_<x>` and its "
                "QV counterpart `qv_<x>` in the spec to have them timed side by side.\n")
    by = {(r.kernel, r.n): r for r in rows}
    ns = sorted({r.n for r in rows})
    head = ["pair", "HT ops", "QV ops", "HT/QV ops", "llvm-mca HT/QV", "port model HT/QV",
            f"C interleaved N={pairs[0].n:,}",
            *(f"{impl} N={n:,}" for n in ns for impl in ("C", "numba"))]  # fmt: skip
    lines = ["### HT/QV: the spec's pairs, measured time ratio beside the counts'", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]  # fmt: skip
    for pair in pairs:
        ht, qv = pair.kernel.split("/")
        cells = [f"`{ht}` / `{qv}`", counts[ht].summary(), counts[qv].summary(),
                 _fmt(counts[ht].total / counts[qv].total if counts[qv].total else math.nan),
                 *(_fmt(predictions.ratio(model, ht, qv) if predictions else math.nan)
                   for model in ("mca", "ports")),
                 _fmt(pair.ratio("HT", "QV"))]  # fmt: skip
        cells += [_fmt(_measured(by, ht, qv, n, impl)) for n in ns for impl in ("C", "numba")]
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "HT/QV ops: the ratio of all operations counted (paper convention); above 1 "
              "favours QV. llvm-mca and the port model: the predicted cycles per element of "
              "each `_batch` call's loops, as in the catalogue's HT/QV table. C interleaved: "
              "the two C kernels timed in the same rounds, the median of the rounds' ratios; "
              "the N= columns divide medians measured apart."]
    if predictions is not None:
        lines += ["", f"Prediction: {predictions.note}."]
    return "\n".join(lines) + "\n"


def _predicted_markdown(predictions: Predictions, by: dict[tuple[str, int], Row]) -> str:
    """The predicted cycles per element beside the measured time, per kernel: their
    quotient would be the clock (GHz) if a model were right, the same for every kernel."""
    n = predictions.n
    head = ["kernel", "loops run (iterations per element)", "llvm-mca cycles", "port cycles",
            "port bound", "packed FP", f"C ns N={n:,}", "llvm-mca cycles/ns"]  # fmt: skip
    lines = [f"Predicted cycles per element (N = {n:,}):", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]  # fmt: skip
    for name, k in predictions.kernels.items():
        row = by.get((name, n))
        ns = row.figures["C"].median if row is not None and "C" in row.figures else math.nan
        loops = ", ".join(f"{len(loop.body)} instr x {per:.3g}" for loop, per in k.loops) or "-"
        cells = [f"`{name}`", loops, _fmt(k.mca), _fmt(k.ports), k.bound, f"{k.packed:.0%}",
                 _fmt(ns), _fmt(k.mca / ns if ns > 0 else math.nan)]  # fmt: skip
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "packed FP: the share of the FP arithmetic in packed (vector) instructions."]
    return "\n".join(lines)
