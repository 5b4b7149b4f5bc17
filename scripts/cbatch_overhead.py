"""Per-call overhead of spatialgen.cbatch at N = 1, beside a raw ctypes call of the
same C function in the same run: ``python scripts/cbatch_overhead.py``."""

from __future__ import annotations

import timeit

import numpy as np

from spatialgen import cbatch


def main() -> None:
    lib = cbatch.load()
    T = np.array([1.0, 0, 0, 0, 0.5, 0, 0])
    v, out = np.ones((1, 3)), np.empty((1, 3))
    raw = lib.qv_apply.raw  # argtypes set: (n, ptr, stride, ...)
    pT, pv, po = T.ctypes.data, v.ctypes.data, out.ctypes.data
    calls = 200_000
    best = {
        "wrapper": min(timeit.repeat(lambda: lib.qv_apply(T, v, out=out), number=calls, repeat=5)),
        "raw ctypes": min(
            timeit.repeat(lambda: raw(1, pT, 0, pv, 3, po, 3), number=calls, repeat=5)
        ),  # fmt: skip
    }
    for name, t in best.items():
        print(f"{name:>10}: {t / calls * 1e6:.2f} us per call")
    print(f"ratio: {best['wrapper'] / best['raw ctypes']:.1f}x ({lib.source})")


if __name__ == "__main__":
    main()
