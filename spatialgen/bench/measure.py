"""Measuring one kernel at one N: every implementation's timer, samples
interleaved so that they share the machine's state, and their medians.

    measure_kernel(harness, subject, op, n, repeats, sample_seconds, dtype) -> Row
    measure_forms(harness, subject, op, n, repeats, sample_seconds)         -> Row
        the kernel's batched forms, float64 and float32, interleaved: FORM_COLUMNS
    measure_broadcast(harness, op, n, repeats, sample_seconds)              -> Row
        one transform (T broadcast) applied to n points: ht_apply and qv_apply
    measure_pair(harness, subject, ht, qv, n, repeats, sample_seconds)      -> Row
        an HT kernel and its QV counterpart in C, interleaved: columns "HT", "QV"

``measure_broadcast`` times the catalogue's kernels (``subject`` says whose the
others are).
"""

from __future__ import annotations

import functools
import math
import random
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from spatialgen import cbatch
from spatialgen.bench.baselines import HAND, Baseline, baselines, reference_baseline
from spatialgen.bench.harness import Harness
from spatialgen.bench.subject import Subject
from spatialgen.samples import sample_inputs
from spatialgen.spec import Operation

# A figure whose samples spread (interquartile range / median) by more than this is flagged.
NOISY = 0.10
# The implementations measured, in the order of the report's columns.
COLUMNS = ("C", "numba", "hand C", "Eigen", "numpy", "scipy", "floor", "store floor")
# The columns of "one transform, N points": the generated batch kernel with T
# broadcast, for a QV the route converting it first (ht_from_qv once, then
# ht_apply_batch with the HT broadcast), the hand-written loop and Eigen's, both
# turning T into a 3x3 matrix once, and numba, numpy and the floor.
BROADCAST_COLUMNS = ("C", "C via HT", "hand C", "Eigen", "numba", "numpy", "floor")
# The batched forms of one kernel timed in the same rounds, float64 and float32: C's
# array-of-structures `_batch` and structure-of-arrays `_soa`, Numba's gufunc and
# `_soa`, and the copy floor of the same bytes, so that what a layout or a precision
# buys, and how far from the memory's limit each is, is a ratio of one run.
FORM_COLUMNS = ("C", "C f32", "C soa", "C soa f32", "numba", "numba f32", "numba soa",
                "numba soa f32", "floor", "floor f32")  # fmt: skip
# The kernels measured with T broadcast, and the C functions of the other columns.
BROADCAST = {
    "ht_apply": {"hand C": "hand_ht_apply_matrix", "Eigen": "eigen_ht_apply_broadcast"},
    "qv_apply": {"C via HT": "sg_qv_apply_via_ht", "hand C": "hand_qv_apply_matrix",
                 "Eigen": "eigen_qv_apply_broadcast"},
}  # fmt: skip


@dataclass
class Figure:
    """Nanoseconds per element: the median of the samples, and their spread."""

    samples: list[float] = field(default_factory=list)

    @property
    def median(self) -> float:
        return statistics.median(self.samples) if self.samples else math.nan

    @property
    def noisy(self) -> bool:
        if len(self.samples) < 4:
            return False
        q = statistics.quantiles(self.samples, n=4)
        return (q[2] - q[0]) / self.median > NOISY

    def text(self) -> str:
        if not self.samples:
            return "-"
        m = self.median
        return f"{'~' if self.noisy else ''}{m:.3g}"


@dataclass
class Row:
    kernel: str
    n: int
    bytes_per_element: int
    figures: dict[str, Figure]
    labels: dict[str, str]  # column -> which variant won (numpy, scipy)

    def ratio(self, a: str, b: str) -> float:
        """Column ``a`` over column ``b``: the median of the ratios of the samples of
        one round (the machine's speed drifts between rounds, 2-10 ns at N = 1e6
        for one loop, and the columns of a round drift together)."""
        fa, fb = self.figures.get(a), self.figures.get(b)
        if fa is None or fb is None or not fa.samples or not fb.samples:
            return math.nan
        if len(fa.samples) != len(fb.samples):
            return fa.median / fb.median
        return statistics.median(x / y for x, y in zip(fa.samples, fb.samples, strict=True))


def _python_timer(fn: Callable[[], Any]) -> Callable[[int], float]:
    def timer(calls: int) -> float:
        t0 = time.perf_counter()
        for _ in range(calls):
            fn()
        return time.perf_counter() - t0

    return timer


def _calls_for(timer: Callable[[int], float], target: float) -> int:
    """Calls per sample so that a sample lasts about ``target`` seconds."""
    t = timer(1)
    t = min(t, timer(1))
    return max(1, int(target / max(t, 1e-7)))


def measure_kernel(
    harness: Harness, subject: Subject, op: Operation, n: int, repeats: int,
    sample_seconds: float, dtype: type = np.float64,
) -> Row:  # fmt: skip
    """Every implementation of one kernel of ``subject`` at one N, samples interleaved
    (hand C, Eigen and scipy for the catalogue's; a spec's numpy is its reference)."""
    # values do not matter to branch-free kernels' timing: the unit axes of `k` are not needed
    inputs = sample_inputs(op, n, dtype=dtype)
    ins = [inputs[p.name] for p in op.inputs]
    outs: list[np.ndarray] = [np.empty((n, p.layout.size), dtype=dtype) for p in op.outputs]
    suffix = "_f32" if dtype == np.float32 else ""
    nread = sum(a.nbytes for a in ins)
    nwrite = sum(a.nbytes for a in outs)
    timers: dict[str, Callable[[int], float]] = {
        "C": harness.batch_timer(subject.symbol(op, "batch" + suffix), [*ins, *outs], len(ins)),
        "floor": harness.floor_timer(nread, nwrite),
        "store floor": harness.floor_timer(nread, nwrite, stores=True),
    }
    gufunc = getattr(subject.batch, op.name + suffix)
    out_arg = outs[0] if len(outs) == 1 else tuple(outs)
    timers["numba"] = _python_timer(lambda: gufunc(*ins, out=out_arg))
    labels: dict[str, str] = {}
    if dtype == np.float64:
        if subject.catalogue and op.name in HAND:
            timers["hand C"] = harness.batch_timer(f"hand_{op.name}", [*ins, *outs], len(ins))
            if harness.eigen:
                timers["Eigen"] = harness.batch_timer(f"eigen_{op.name}", [*ins, *outs], len(ins))
        contenders: dict[str, list[Baseline]] = (
            baselines(op.name) if subject.catalogue else
            {"numpy": reference_baseline(subject.references.get(op.name))})  # fmt: skip
        for column, codes in contenders.items():
            # the fastest variant, chosen on a short trial, is the one measured
            best, best_t = None, math.inf
            for bl in codes:
                data = bl.setup(dict(inputs))
                t = _python_timer(functools.partial(bl.run, data))
                trial = min(t(1), t(1))
                if trial < best_t:
                    best, best_t = (bl, t), trial
            if best is not None:
                timers[column] = best[1]
                labels[column] = best[0].label
    bpe = (nread + nwrite) // n
    return Row(op.name, n, bpe, _sample(timers, n, repeats, sample_seconds), labels)


def _sample(
    timers: dict[str, Callable[[int], float]], n: int, repeats: int, sample_seconds: float
) -> dict[str, Figure]:
    """Every timer's figure, nanoseconds per element: ``repeats`` rounds, each
    timer once per round, so that all share the machine's state. Each sample
    follows one untimed call of its own, and each round takes the timers in its
    own (seeded) order: in a fixed order, the same code came out up to 1.4x
    slower after one neighbour than after another (at N = 1e6, on a shared
    machine), a bias a ratio of two columns would keep."""
    calls = {k: _calls_for(t, sample_seconds) for k, t in timers.items()}
    figures = {k: Figure() for k in timers}
    order, rng = list(timers), random.Random(n)
    for _ in range(repeats):
        for k in order:
            timers[k](1)
            figures[k].samples.append(timers[k](calls[k]) / calls[k] / n * 1e9)
        rng.shuffle(order)
    return figures


def measure_pair(
    harness: Harness, subject: Subject, ht: Operation, qv: Operation, n: int, repeats: int,
    sample_seconds: float,
) -> Row:  # fmt: skip
    """The C batch kernels ``ht`` and ``qv`` of ``subject`` timed in the same rounds,
    so that their ratio (``row.ratio("HT", "QV")``) is not the drift of the machine
    between two rows measured apart (up to 1.5x between runs at N = 1000 on a shared
    machine); the row's kernel reads ``<ht>/<qv>``."""
    timers = {}
    for column, op in (("HT", ht), ("QV", qv)):
        inputs = sample_inputs(op, n)
        arrays = [inputs[p.name] for p in op.inputs]
        arrays += [np.empty((n, p.layout.size)) for p in op.outputs]
        timers[column] = harness.batch_timer(subject.symbol(op, "batch"), arrays, len(op.inputs))
    return Row(f"{ht.name}/{qv.name}", n, 0, _sample(timers, n, repeats, sample_seconds), {})


def _rotation(name: str, T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The rotation matrix and translation of one HT or QV, as numpy code gets them."""
    if name == "ht_apply":
        o, a = T[:3], T[3:6]
        return np.column_stack([np.cross(o, a), o, a]), T[6:]
    s, x, y, z = T[:4]
    R = np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - s * z), 2 * (x * z + s * y)],
        [2 * (x * y + s * z), 1 - 2 * (x * x + z * z), 2 * (y * z - s * x)],
        [2 * (x * z - s * y), 2 * (y * z + s * x), 1 - 2 * (x * x + y * y)],
    ])  # fmt: skip
    return R, T[4:]


def measure_broadcast(
    harness: Harness, op: Operation, n: int, repeats: int, sample_seconds: float
) -> Row:
    """One transform applied to ``n`` points (``op`` is ht_apply or qv_apply, its T
    broadcast: stride 0), every implementation of :data:`BROADCAST_COLUMNS`
    interleaved; the row's kernel reads ``<name> (T broadcast)``."""
    import spatialkernels.batch as nb

    inputs = sample_inputs(op, n)
    T, v = np.ascontiguousarray(inputs["T"][0]), inputs["v"]
    out = np.empty((n, 3))
    arrays, strides = [T, v, out], [0, 3, 3]
    symbol = f"{cbatch.PACKAGE}_{op.name}_batch"
    timers = {"C": harness.batch_timer(symbol, arrays, 2, strides)}
    for column, fn in BROADCAST[op.name].items():
        if column != "Eigen" or harness.eigen:
            timers[column] = harness.batch_timer(fn, arrays, 2, strides)
    gufunc = getattr(nb, op.name)
    timers["numba"] = _python_timer(lambda: gufunc(T, v, out=out))
    R, p = _rotation(op.name, T)
    # einsum, not v @ R.T: numpy hands one large product to a multithreaded BLAS,
    # whose threads, spinning after the call, took the cores from the next timer
    timers["numpy"] = _python_timer(
        lambda: np.add(np.einsum("ij,nj->ni", R, v, out=out), p, out=out)
    )
    timers["floor"] = harness.floor_timer(v.nbytes, out.nbytes)
    figures = _sample(timers, n, repeats, sample_seconds)
    labels = {"numpy": "R once, einsum + p"}
    return Row(f"{op.name} (T broadcast)", n, (v.nbytes + out.nbytes) // n, figures, labels)


def measure_forms(
    harness: Harness, subject: Subject, op: Operation, n: int, repeats: int,
    sample_seconds: float,
) -> Row:  # fmt: skip
    """Every column of :data:`FORM_COLUMNS` for one kernel of ``subject`` at one N,
    samples interleaved: the same values in each form, in ``(n, size)`` arrays for
    ``_batch`` and the gufunc, their component-major transposes ``(size, n)`` for ``_soa``."""
    timers: dict[str, Callable[[int], float]] = {}
    soa = getattr(subject.batch, op.name + "_soa")
    gufunc = getattr(subject.batch, op.name)  # numpy picks its float32 loop for float32 arrays
    for dtype, suffix in ((np.float64, ""), (np.float32, "_f32")):
        inputs = sample_inputs(op, n, dtype=dtype)
        ins = [np.ascontiguousarray(inputs[p.name]) for p in op.inputs]
        outs = [np.empty((n, p.layout.size), dtype) for p in op.outputs]
        soa_ins = [np.ascontiguousarray(a.T) for a in ins]
        soa_outs = [np.empty((p.layout.size, n), dtype) for p in op.outputs]
        column = " f32" if suffix else ""
        timers["C" + column] = harness.batch_timer(subject.symbol(op, "batch" + suffix),
                                                   [*ins, *outs], len(ins))  # fmt: skip
        timers["C soa" + column] = harness.soa_timer(subject.symbol(op, "soa" + suffix),
                                                     [*soa_ins, *soa_outs])  # fmt: skip
        out_arg = outs[0] if len(outs) == 1 else tuple(outs)
        soa_out = soa_outs[0] if len(soa_outs) == 1 else tuple(soa_outs)
        timers["numba" + column] = _python_timer(functools.partial(gufunc, *ins, out=out_arg))
        timers["numba soa" + column] = _python_timer(functools.partial(soa, *soa_ins, out=soa_out))
        timers["floor" + column] = harness.floor_timer(sum(a.nbytes for a in ins),
                                                       sum(a.nbytes for a in outs))  # fmt: skip
    bpe = 8 * sum(p.layout.size for p in (*op.inputs, *op.outputs))  # float64's
    return Row(op.name, n, bpe, _sample(timers, n, repeats, sample_seconds), {})
