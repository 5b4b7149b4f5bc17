#!/usr/bin/env python3
"""Do streaming (non-temporal) stores pay out of cache? Issue 12 asks the batch C to
sit within 1.1x of the ordinary-store floor at N = 1e6, "and below it where streaming
stores pay". This times, for the bytes each kernel reads and writes per element, a
copy of those bytes with ordinary stores (the bench's "store floor") against the
same copy with AVX streaming stores (``_mm256_stream_pd`` and a fence), and the
kernel's ``_batch`` itself, interleaved round by round; it prints the medians and
the ratios. A streaming floor below the ordinary one is what a kernel with
streaming stores could gain.

    python scripts/bench_streaming.py [--n 1000000] [--rounds 15] [--c-dir DIR/c]

x86-64 with AVX only (the streaming copy is AVX code).
"""

from __future__ import annotations

import argparse
import ctypes
import functools
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from spatialgen import cbatch
from spatialgen.pipeline import default_operations
from spatialgen.samples import sample_inputs

KERNELS = ("ht_apply", "qv_apply", "ht_compose", "qv_compose", "ht_inverse", "qv_inverse")

# Copies nwrite bytes of src to dst (reading the rest of nread too), `calls` times;
# returns the seconds taken. streaming: 32-byte non-temporal stores (which must be
# 32-byte aligned: the first values are copied one by one up to such an address),
# then a fence.
HARNESS = r"""
#define _POSIX_C_SOURCE 199309L
#include <immintrin.h>
#include <stddef.h>
#include <stdint.h>
#include <time.h>
static uint64_t sink;
static double now(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}
__attribute__((optimize("no-tree-loop-distribute-patterns")))
double copy_floor(const double *src, size_t nread, double *dst, size_t nwrite, long calls,
                  int streaming)
{
    double t0 = now();
    for (long c = 0; c < calls; ++c) {
        size_t copied = nread < nwrite ? nread : nwrite, k = copied / 8;
        if (streaming) {
            size_t i = 0;
            for (; i < k && (uintptr_t)(dst + i) % 32; ++i) dst[i] = src[i];  /* aligned */
            for (; i + 4 <= k; i += 4) _mm256_stream_pd(dst + i, _mm256_loadu_pd(src + i));
            for (; i < k; ++i) dst[i] = src[i];
            _mm_sfence();
        } else {
            for (size_t i = 0; i < k; ++i) dst[i] = src[i];
        }
        uint64_t x = 0;
        const uint64_t *rest = (const uint64_t *)src + k;
        for (size_t i = 0; i < (nread - copied) / 8; ++i) x ^= rest[i];
        sink ^= x;
    }
    return now() - t0;
}
typedef void (*b11)(ptrdiff_t, const void *, ptrdiff_t, void *, ptrdiff_t);
typedef void (*b21)(ptrdiff_t, const void *, ptrdiff_t, const void *, ptrdiff_t, void *,
                    ptrdiff_t);
double time_batch(void (*fn)(void), int nin, ptrdiff_t n, void **p, const ptrdiff_t *s,
                  long calls)
{
    double t0 = now();
    for (long c = 0; c < calls; ++c) {
        if (nin == 1) ((b11)fn)(n, p[0], s[0], p[1], s[1]);
        else ((b21)fn)(n, p[0], s[0], p[1], s[1], p[2], s[2]);
    }
    return now() - t0;
}
"""


def _harness(folder: Path) -> ctypes.CDLL:
    source, lib = folder / "streaming.c", folder / "libstreaming.so"
    source.write_text(HARNESS)
    subprocess.run(["gcc", "-std=c99", "-O3", "-march=native", "-shared", "-fPIC",
                    str(source), "-o", str(lib)], check=True)  # fmt: skip
    h = ctypes.CDLL(str(lib))
    h.copy_floor.restype = h.time_batch.restype = ctypes.c_double
    return h


def _measure(h: ctypes.CDLL, lib: ctypes.CDLL, name: str, n: int, rounds: int
             ) -> tuple[int, dict[str, list[float]]]:  # fmt: skip
    """Bytes per element of ``name`` and, per contender, nanoseconds per element of each round."""
    op = default_operations()[name]
    sample = sample_inputs(op, n)
    ins = [np.ascontiguousarray(sample[p.name]) for p in op.inputs]
    outs = [np.empty((n, p.layout.size)) for p in op.outputs]
    nread, nwrite = sum(a.nbytes for a in ins), sum(a.nbytes for a in outs)
    src = np.concatenate([a.ravel() for a in ins])
    dst = np.empty(nwrite // 8)
    pointers = (ctypes.c_void_p * 3)(*[a.ctypes.data for a in (*ins, *outs)])
    strides = (ctypes.c_ssize_t * 3)(*[a.shape[1] for a in (*ins, *outs)])
    fn = ctypes.cast(getattr(lib, f"{cbatch.PACKAGE}_{name}_batch"), ctypes.c_void_p)
    copy = functools.partial(h.copy_floor, ctypes.c_void_p(src.ctypes.data),
                             ctypes.c_size_t(nread), ctypes.c_void_p(dst.ctypes.data),
                             ctypes.c_size_t(nwrite), ctypes.c_long(1))  # fmt: skip
    timers = {
        "store": functools.partial(copy, 0),
        "streaming": functools.partial(copy, 1),
        "C": functools.partial(h.time_batch, fn, len(ins), ctypes.c_ssize_t(n), pointers,
                               strides, ctypes.c_long(1)),
    }  # fmt: skip
    for t in timers.values():
        t()  # the pages touched once before any is timed
    times: dict[str, list[float]] = {k: [] for k in timers}
    for _ in range(rounds):
        for k, t in timers.items():
            times[k].append(t() / n * 1e9)
    return (nread + nwrite) // n, times


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=1_000_000)
    parser.add_argument("--rounds", type=int, default=15)
    parser.add_argument("--c-dir", type=Path, default=None)
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="bench-streaming-") as tmp:
        h = _harness(Path(tmp))
        lib = cbatch.load(source_dir=args.c_dir).cdll
        print("| kernel | N | bytes/element | store floor ns | streaming floor ns "
              "| streaming / store | C _batch / store floor |")  # fmt: skip
        print("|---|---|---|---|---|---|---|")
        for name in KERNELS:
            nbytes, times = _measure(h, lib, name, args.n, args.rounds)
            med = {k: statistics.median(v) for k, v in times.items()}

            def ratio(a: str, b: str, times: dict[str, list[float]] = times) -> float:
                return statistics.median(x / y for x, y in zip(times[a], times[b], strict=True))

            print(f"| {name} | {args.n:,} | {nbytes} | {med['store']:.2f} "
                  f"| {med['streaming']:.2f} | {ratio('streaming', 'store'):.2f} "
                  f"| {ratio('C', 'store'):.2f} |")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
