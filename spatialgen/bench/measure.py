"""Measuring one kernel at one N: every implementation's timer, samples
interleaved so that they share the machine's state, and their medians.

    measure_kernel(harness, op, n, repeats, sample_seconds, dtype) -> Row
"""

from __future__ import annotations

import functools
import math
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from spatialgen import cbatch
from spatialgen.bench.baselines import HAND, baselines
from spatialgen.bench.harness import Harness
from spatialgen.samples import sample_inputs
from spatialgen.spec import Operation

# A figure whose samples spread (interquartile range / median) by more than this is flagged.
NOISY = 0.10
# The implementations measured, in the order of the report's columns.
COLUMNS = ("C", "numba", "hand C", "numpy", "scipy", "floor", "store floor")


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
        fa, fb = self.figures.get(a), self.figures.get(b)
        if fa is None or fb is None or not fa.samples or not fb.samples:
            return math.nan
        return fa.median / fb.median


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
    harness: Harness, op: Operation, n: int, repeats: int, sample_seconds: float,
    dtype: type = np.float64,
) -> Row:  # fmt: skip
    """Every implementation of one kernel at one N, samples interleaved."""
    import spatialkernels.batch as nb

    # values do not matter to branch-free kernels' timing: the unit axes of `k` are not needed
    inputs = sample_inputs(op, n, dtype=dtype)
    ins = [inputs[p.name] for p in op.inputs]
    outs: list[np.ndarray] = [np.empty((n, p.layout.size), dtype=dtype) for p in op.outputs]
    suffix = "_f32" if dtype == np.float32 else ""
    nread = sum(a.nbytes for a in ins)
    nwrite = sum(a.nbytes for a in outs)
    symbol = f"{cbatch.PACKAGE}_{op.name}_batch{suffix}"
    timers: dict[str, Callable[[int], float]] = {
        "C": harness.batch_timer(symbol, [*ins, *outs], len(ins)),
        "floor": harness.floor_timer(nread, nwrite),
        "store floor": harness.floor_timer(nread, nwrite, stores=True),
    }
    gufunc = getattr(nb, op.name + suffix)
    out_arg = outs[0] if len(outs) == 1 else tuple(outs)
    timers["numba"] = _python_timer(lambda: gufunc(*ins, out=out_arg))
    labels: dict[str, str] = {}
    if dtype == np.float64:
        if op.name in HAND:
            timers["hand C"] = harness.batch_timer(f"hand_{op.name}", [*ins, *outs], len(ins))
        for column, codes in baselines(op.name).items():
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
    calls = {k: _calls_for(t, sample_seconds) for k, t in timers.items()}
    figures = {k: Figure() for k in timers}
    for _ in range(repeats):
        for k, t in timers.items():
            figures[k].samples.append(t(calls[k]) / calls[k] / n * 1e9)
    bpe = (nread + nwrite) // n
    return Row(op.name, n, bpe, figures, labels)
