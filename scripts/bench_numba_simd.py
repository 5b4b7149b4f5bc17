"""Numba gufunc, Numba structure-of-arrays (``k_soa``) and C ``k_batch`` on the
same elements, in float64 and float32 (issue 12's targets: the Numba batch within
1.5x of the C in cache, float32 at least 1.7x faster than float64 in cache).

    python scripts/bench_numba_simd.py [--build DIR] [--rounds R]

``--build DIR`` is a folder ``spatialgen build --out DIR`` wrote (built there first
when it has no ``python/``): its Numba package is imported from ``DIR/python`` and
its C compiled by :func:`spatialgen.cbatch.load` with the library's flags
(-O3 -march=native). Each round times every form once, one after the other
(interleaved, so that a slower moment of a shared machine hits them all); the
table gives the median over the rounds of nanoseconds per element and ratios of
those medians. N = 1,000 and 10,000 fit in L1/L2 ("in cache"); 1,000,000 does not.
The gufunc and C take (N, size) arrays, ``_soa`` (size, N) ones; every form writes
into an ``out=`` given, so no allocation is timed. ``parallel/1`` is the
``_parallel`` gufunc on one thread. At N = 1,000 a call's fixed cost (checks,
dispatch: microseconds) is most of it, so each form is also timed on one element
and the ``loop`` ratios compare (t(N) - t(1)) / (N - 1), the loops alone ("n/a"
where the loop is less than a fifth of the call: the difference is noise).
"""

from __future__ import annotations

import argparse
import importlib
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from types import ModuleType

import numpy as np

KERNELS = ("ht_apply", "qv_apply", "ht_compose", "qv_compose")
SIZES = (1_000, 10_000, 1_000_000)
BUDGET = 0.004  # seconds per sample: enough calls to make a timer tick negligible


def _build(folder: Path) -> None:
    if not (folder / "python").is_dir():
        repo = Path(__file__).resolve().parents[1]
        subprocess.run([sys.executable, "-m", "spatialgen.cli", "build", "--out", str(folder)],
                       check=True, cwd=repo)  # fmt: skip


def _sample(fn: Callable[[], object], calls: int) -> float:
    start = time.perf_counter()
    for _ in range(calls):
        fn()
    return time.perf_counter() - start


def _forms(batch: ModuleType, lib: object, name: str, dtype: type, n: int
           ) -> dict[str, Callable[[], object]]:  # fmt: skip
    """The calls to time: each form of kernel ``name`` on the same n elements."""
    from spatialgen.pipeline import default_operations
    from spatialgen.samples import sample_inputs

    op = default_operations()[name]
    sample = sample_inputs(op, n, seed=0)
    aos = [np.ascontiguousarray(sample[p.name], dtype=dtype) for p in op.inputs]
    soa = [np.ascontiguousarray(a.T) for a in aos]
    out = np.empty((n, op.outputs[0].layout.size), dtype)
    out_c, out_soa = np.empty_like(out), np.ascontiguousarray(out.T)
    gufunc, parallel = getattr(batch, name), getattr(batch, f"{name}_parallel")
    soa_k = getattr(batch, f"{name}_soa")
    c = getattr(lib, name + ("_f32" if dtype == np.float32 else ""))
    return {
        "gufunc": lambda: gufunc(*aos, out=out),
        "parallel/1": lambda: parallel(*aos, out=out),
        "soa": lambda: soa_k(*soa, out=out_soa),
        "C batch": lambda: c(*aos, out=out_c),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--build", type=Path, default=Path("/tmp/nsimd_out"))
    parser.add_argument("--rounds", type=int, default=15)
    args = parser.parse_args(argv)
    args.build = args.build.resolve()  # the import's path is absolute
    _build(args.build)
    sys.path.insert(0, str(args.build / "python"))
    import numba

    from spatialgen import cbatch

    batch = importlib.import_module("spatialkernels.batch")
    assert Path(batch.__file__).is_relative_to(args.build), batch.__file__
    lib = cbatch.load(source_dir=args.build / "c")
    numba.set_num_threads(1)  # parallel/1: the threaded gufunc's own overhead
    rows = []
    for name in KERNELS:
        for n in SIZES:
            # each form at n elements and at one (its cost per call), float64 and float32
            forms = {(dt, m): _forms(batch, lib, name, dt, m)
                     for dt in (np.float64, np.float32) for m in (n, 1)}  # fmt: skip
            calls, times = {}, {}
            for key, fs in forms.items():  # compile, warm, and size each sample
                for label, fn in fs.items():
                    fn()
                    once = _sample(fn, 3) / 3
                    calls[key, label] = max(1, int(BUDGET / max(once, 1e-9)))
                    times[key, label] = []
            for _ in range(args.rounds):
                for key, fs in forms.items():
                    for label, fn in fs.items():
                        c = calls[key, label]
                        times[key, label].append(_sample(fn, c) / c)
            rows.append((name, n, times))
    print(_table(rows))
    return 0


Times = dict[tuple[tuple[type, int], str], list[float]]


def _table(rows: list[tuple[str, int, Times]]) -> str:
    """ns per element (whole call) and ratios of the loops alone: a form's time per
    element once its cost per call (its time on one element) is taken off."""
    head = ("| kernel | N | dtype | gufunc ns | soa ns | C ns | parallel/1 ns | gufunc/C | soa/C |"
            " loop gufunc/C | loop soa/C | loop f64/f32 gufunc | loop f64/f32 soa |"
            " loop f64/f32 C |")  # fmt: skip
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    forms = ("gufunc", "soa", "C batch", "parallel/1")
    for name, n, times in rows:
        med = {k: statistics.median(v) for k, v in times.items()}

        def loop(dt: type, label: str, med: dict = med, n: int = n) -> float | None:
            whole, one = med[(dt, n), label], med[(dt, 1), label]
            return (whole - one) / (n - 1) if whole - one > whole / 5 else None

        def ratio(a: float | None, b: float | None) -> str:
            return "n/a" if a is None or b is None else f"{a / b:.2f}"

        for dt in (np.float64, np.float32):
            ns = [f"{med[(dt, n), f] / n * 1e9:.2f}" for f in forms]
            whole = [f"{med[(dt, n), f] / med[(dt, n), 'C batch']:.2f}" for f in ("gufunc", "soa")]
            inner = [ratio(loop(dt, f), loop(dt, "C batch")) for f in ("gufunc", "soa")]
            speedup = [""] * 3 if dt is np.float64 else [
                ratio(loop(np.float64, f), loop(np.float32, f)) for f in forms[:3]]  # fmt: skip
            cells = [f"{name}", f"{n:,}", dt.__name__, *ns, *whole, *inner, *speedup]
            lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


if __name__ == "__main__":
    raise SystemExit(main())
