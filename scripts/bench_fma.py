"""Time each kernel's paper-form batch loop (``k_batch``) against its FMA form
(``k_batch_fma``), in C, float64 and float32, at N = 1e3 and 1e6.

    python scripts/bench_fma.py --c-dir /tmp/fma_out/c [--batch-dir generated/c] [--rounds 9]
                                [--out bench_fma.md]

Both are compiled with the project's flags (``spatialgen.cbatch.FLAGS``: -std=c99
-O3 -march=native ...) into one library with a small C harness that calls a function
``reps`` times between two clock readings, so that no Python call is timed. The two
forms alternate within each round (interleaved, so that a change of the machine's
load hits both), and a row gives the median of the rounds' ratios fma / batch (< 1:
the FMA form is faster) beside each form's median nanoseconds per element.
"""

from __future__ import annotations

import argparse
import ctypes
import statistics
import tempfile
from pathlib import Path

import numpy as np

from spatialgen.cbatch import FLAGS
from spatialgen.pipeline import default_operations
from spatialgen.samples import sample_inputs
from spatialgen.toolchain import compile_shared

KERNELS = (
    "ht_apply", "ht_compose", "ht_inverse", "ht_normalize", "ht_apply_normalized",
    "ht_compose_normalized", "ht_inverse_normalized", "qv_apply", "qv_compose", "qv_inverse",
    "quat_normalize", "qv_apply_normalized", "qv_compose_normalized", "qv_inverse_normalized",
)  # fmt: skip
SIZES = (1_000, 1_000_000)
TARGET_SECONDS = 0.02  # per measurement: enough calls to pass the clock's resolution
PREFIX = "spatialkernels_"


def harness(names: list[str]) -> str:
    """C that times ``reps`` calls of each batch function given its operands' pointers
    (contiguous: strides are the operands' sizes)."""
    ops = default_operations()
    lines = ["#define _POSIX_C_SOURCE 199309L", "#include <stddef.h>", "#include <time.h>",
             '#include "spatialkernels_batch.h"', '#include "spatialkernels_fma.h"',
             "static double now(void) {", "    struct timespec t;",
             "    clock_gettime(CLOCK_MONOTONIC, &t);",
             "    return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;", "}"]  # fmt: skip
    for name in names:
        op = ops[name]
        ports = [*op.inputs, *op.outputs]
        for real, suffix in (("double", ""), ("float", "_f32")):
            for form in ("_batch", "_batch_fma"):
                fn = f"{PREFIX}{name}{form}{suffix}"
                args = ", ".join(f"({'const ' if p in op.inputs else ''}{real} *)p[{i}], "
                                 f"{p.layout.size}" for i, p in enumerate(ports))  # fmt: skip
                lines += [f"double time_{fn}(ptrdiff_t n, int reps, void **p);",
                          f"double time_{fn}(ptrdiff_t n, int reps, void **p) {{",
                          "    const double t0 = now();",
                          f"    for (int r = 0; r < reps; ++r) {fn}(n, {args});",
                          "    return now() - t0;", "}"]  # fmt: skip
    return "\n".join(lines) + "\n"


def build(c_dir: Path, batch_dir: Path, names: list[str], tmp: Path,
          flags: tuple[str, ...] = FLAGS) -> ctypes.CDLL:  # fmt: skip
    """The paper form's batch C of ``batch_dir``, the FMA form of ``c_dir`` and the
    harness, in one library."""
    (tmp / "harness.c").write_text(harness(names))
    sources = [batch_dir / "spatialkernels.c", batch_dir / "spatialkernels_batch.c",
               c_dir / "spatialkernels_fma.c", tmp / "harness.c"]  # fmt: skip
    return ctypes.CDLL(str(compile_shared(sources, tmp, "benchfma", flags, [batch_dir, c_dir])))


def measure(lib: ctypes.CDLL, name: str, n: int, f32: bool, rounds: int) -> list[float]:
    """[batch ns/element, fma ns/element, median ratio fma/batch] over ``rounds``."""
    op = default_operations()[name]
    dtype = np.float32 if f32 else np.float64
    sample = sample_inputs(op, n, seed=1)
    arrays = [np.ascontiguousarray(sample[p.name], dtype=dtype) for p in op.inputs]
    arrays += [np.zeros((n, p.layout.size), dtype) for p in op.outputs]
    ptrs = (ctypes.c_void_p * len(arrays))(*[a.ctypes.data for a in arrays])
    suffix = "_f32" if f32 else ""
    fns = []
    for form in ("_batch", "_batch_fma"):
        fn = getattr(lib, f"time_{PREFIX}{name}{form}{suffix}")
        fn.argtypes = [ctypes.c_ssize_t, ctypes.c_int, ctypes.c_void_p]
        fn.restype = ctypes.c_double
        fns.append(fn)
    once = max(fns[0](n, 1, ptrs), 1e-9)  # warm: pages touched, caches filled
    reps = max(1, int(TARGET_SECONDS / once))
    times: list[list[float]] = [[], []]
    for r in range(rounds):
        order = (0, 1) if r % 2 == 0 else (1, 0)
        for k in order:
            times[k].append(fns[k](n, reps, ptrs) / reps / n * 1e9)
    ratio = statistics.median(f / b for b, f in zip(times[0], times[1], strict=True))
    return [statistics.median(times[0]), statistics.median(times[1]), ratio]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--c-dir", type=Path, required=True,
                        help="the c/ folder of a build (spatialgen build --out DIR)")  # fmt: skip
    parser.add_argument("--batch-dir", type=Path,
                        help="where the paper form's batch C is (default: --c-dir)")  # fmt: skip
    parser.add_argument("--rounds", type=int, default=9)
    parser.add_argument("--kernels", nargs="+", default=list(KERNELS), choices=KERNELS)
    parser.add_argument("--march", default="native",
                        help="-march= (x86-64: a portable wheel's code, fma() a libm call)")
    parser.add_argument("--out", type=Path, help="also write the table here (Markdown)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench-fma-") as tmp:
        batch_dir = args.batch_dir or args.c_dir
        flags = tuple(f"-march={args.march}" if f == "-march=native" else f for f in FLAGS)
        lib = build(args.c_dir, batch_dir, args.kernels, Path(tmp), flags)
        head = "| kernel | precision | N | batch ns/elem | batch_fma ns/elem | fma / batch |"
        lines = [f"`_batch` of {batch_dir}, `_batch_fma` of {args.c_dir}; flags: "
                 f"{' '.join(flags)}; {args.rounds} interleaved rounds, medians.", "",
                 head, "|---|---|---|---|---|---|"]  # fmt: skip
        print("\n".join(lines), flush=True)
        for name in args.kernels:
            for f32 in (False, True):
                for n in SIZES:
                    b, f, ratio = measure(lib, name, n, f32, args.rounds)
                    row = (f"| `{name}` | {'float32' if f32 else 'float64'} | {n:.0e} | "
                           f"{b:.2f} | {f:.2f} | {ratio:.2f} |")  # fmt: skip
                    print(row, flush=True)
                    lines.append(row)
    if args.out:
        args.out.write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
