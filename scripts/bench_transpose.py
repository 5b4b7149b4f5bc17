#!/usr/bin/env python3
"""How fast the C batch's in-register transposes can run (issue 12: what bounds the
array-of-structures ``_batch`` in cache): 4x4 tiles of float64 loaded from ``(n, 8)``
rows and transposed, then a dozen multiply-adds per group of 4 elements, three ways
timed in turn in one process:

- ``permute``: four 256-bit loads, 4 unpacks and 4 ``vperm2f128`` per tile (the
  emitter's ``spatialkernels_transpose_pd``);
- ``insert``: 128-bit halves put side by side as they are loaded (``vinsertf128``
  from memory, as the emitter's half chunk does), then 4 unpacks;
- ``blend``: each 128-bit half loaded into both lanes (``vbroadcastf128``, a load)
  and two such joined by ``vblendpd``, then 4 unpacks: half the shuffles of
  ``permute``, if the broadcasts and blends take no shuffle slot.

    python scripts/bench_transpose.py [--n 1000] [--rounds 7]

Prints ns per element for each and each one's ratio to ``permute`` (the median of the
rounds' ratios). Needs AVX and a C compiler. Every way computes the same sums
(checked before timing).
"""

from __future__ import annotations

import argparse
import ctypes
import statistics
import tempfile
from pathlib import Path

from spatialgen import toolchain

SOURCE = r"""
#define _POSIX_C_SOURCE 200809L
#include <immintrin.h>
#include <time.h>
#define S 8
static double now(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}
static inline void permute(__m256d *r, const double *p)
{
    for (int j = 0; j < 4; ++j) r[j] = _mm256_loadu_pd(p + j * S);
    const __m256d t0 = _mm256_unpacklo_pd(r[0], r[1]), t1 = _mm256_unpackhi_pd(r[0], r[1]);
    const __m256d t2 = _mm256_unpacklo_pd(r[2], r[3]), t3 = _mm256_unpackhi_pd(r[2], r[3]);
    r[0] = _mm256_permute2f128_pd(t0, t2, 0x20);
    r[1] = _mm256_permute2f128_pd(t1, t3, 0x20);
    r[2] = _mm256_permute2f128_pd(t0, t2, 0x31);
    r[3] = _mm256_permute2f128_pd(t1, t3, 0x31);
}
static inline void insert(__m256d *r, const double *p)
{
    const __m256d a0 = _mm256_loadu2_m128d(p + 2 * S, p);
    const __m256d a1 = _mm256_loadu2_m128d(p + 3 * S, p + S);
    const __m256d b0 = _mm256_loadu2_m128d(p + 2 * S + 2, p + 2);
    const __m256d b1 = _mm256_loadu2_m128d(p + 3 * S + 2, p + S + 2);
    r[0] = _mm256_unpacklo_pd(a0, a1);
    r[1] = _mm256_unpackhi_pd(a0, a1);
    r[2] = _mm256_unpacklo_pd(b0, b1);
    r[3] = _mm256_unpackhi_pd(b0, b1);
}
static inline __m256d halves(const double *lo, const double *hi)
{
    return _mm256_blend_pd(_mm256_broadcast_pd((const __m128d *)lo),
                           _mm256_broadcast_pd((const __m128d *)hi), 0xC);
}
static inline void blend(__m256d *r, const double *p)
{
    const __m256d a0 = halves(p, p + 2 * S), a1 = halves(p + S, p + 3 * S);
    const __m256d b0 = halves(p + 2, p + 2 * S + 2), b1 = halves(p + S + 2, p + 3 * S + 2);
    r[0] = _mm256_unpacklo_pd(a0, a1);
    r[1] = _mm256_unpackhi_pd(a0, a1);
    r[2] = _mm256_unpacklo_pd(b0, b1);
    r[3] = _mm256_unpackhi_pd(b0, b1);
}
#define BODY(tile)                                                                   \
    __m256d acc = _mm256_setzero_pd(), acc2 = _mm256_setzero_pd();                   \
    for (long i = 0; i + 4 <= n; i += 4) {                                           \
        __m256d r[8];                                                                \
        tile(r, x + i * S);                                                          \
        tile(r + 4, x + i * S + 4);                                                  \
        acc += r[0] * r[1] + r[2] * r[3] - r[4] * r[5];                              \
        acc2 += r[6] * r[7] + r[0] * r[5] - r[1] * r[4];                             \
        acc2 += r[2] * r[6] - r[3] * r[7];                                           \
    }                                                                                \
    acc += acc2;                                                                     \
    double lanes[4];                                                                 \
    _mm256_storeu_pd(lanes, acc);                                                    \
    return lanes[0] + lanes[1] + lanes[2] + lanes[3];
__attribute__((noinline)) static double run_permute(long n, const double *x) { BODY(permute) }
__attribute__((noinline)) static double run_insert(long n, const double *x) { BODY(insert) }
__attribute__((noinline)) static double run_blend(long n, const double *x) { BODY(blend) }
/* seconds for `calls` calls of one way (0 permute, 1 insert); its sum in *sum */
double sg_time(int way, long calls, long n, const double *x, double *sum)
{
    double t0 = now(), s = 0.0;
    for (long c = 0; c < calls; ++c) {
        __asm__ volatile("" ::: "memory"); /* x may have changed: each call is made */
        s += way == 2 ? run_blend(n, x) : way ? run_insert(n, x) : run_permute(n, x);
    }
    *sum = s;
    return now() - t0;
}
"""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=1000, help="elements (a multiple of 4)")
    parser.add_argument("--rounds", type=int, default=7, help="samples per figure (median)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench-transpose-") as tmp:
        source = Path(tmp) / "transpose.c"
        source.write_text(SOURCE)
        path = toolchain.compile_shared([source], Path(tmp), "transpose",
                                        ["-O3", "-march=native", "-shared", "-fPIC"])  # fmt: skip
        lib = ctypes.CDLL(str(path))
    lib.sg_time.restype = ctypes.c_double
    real_ptr = ctypes.POINTER(ctypes.c_double)
    lib.sg_time.argtypes = [ctypes.c_int, ctypes.c_long, ctypes.c_long, real_ptr, real_ptr]
    n = args.n - args.n % 4
    x = (ctypes.c_double * (n * 8))(*[(i % 17) * 0.25 for i in range(n * 8)])
    ways = ("permute", "insert", "blend")
    sums = [ctypes.c_double() for _ in ways]
    for way in range(len(ways)):
        lib.sg_time(way, 1, n, x, ctypes.byref(sums[way]))
    if len({s.value for s in sums}) != 1:
        raise SystemExit(f"the ways differ: {[s.value for s in sums]}")
    calls = max(1, int(2e7 // n))
    times: list[list[float]] = [[] for _ in ways]
    for r in range(args.rounds):
        for j in range(len(ways)):  # each goes first in turn
            way = (r + j) % len(ways)
            times[way].append(lib.sg_time(way, calls, n, x, ctypes.byref(sums[way])) / (calls * n))
    figures = ", ".join(
        f"{w} {statistics.median(t) * 1e9:.3f}" for w, t in zip(ways, times, strict=True)
    )
    ratios = ", ".join(
        f"{w}/permute {statistics.median(b / a for a, b in zip(times[0], t, strict=True)):.2f}"
        for w, t in zip(ways[1:], times[1:], strict=True)
    )
    print(f"n = {n}: ns per element: {figures}; {ratios} (median of {args.rounds} rounds)")

if __name__ == "__main__":
    main()
