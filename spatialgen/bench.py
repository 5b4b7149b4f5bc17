"""The benchmark of the batched kernels: nanoseconds per element of every kernel,
HT against QV, on the machine at hand.

For each kernel and each N (one that fits in cache, one that does not) it
times, interleaved in the same run so that they share the machine's state:

* ``C``: the generated ``<kernel>_batch``, timed from C (no Python per call);
* ``numba``: the generated gufunc ``spatialkernels.batch.<kernel>`` with ``out=``;
* ``hand C``: a straightforward hand-written C loop, compiled the same way
  (apply, compose and inverse only);
* ``numpy``: the fastest of the vectorized numpy codes a user would write
  (matmul or einsum on (N,4,4) and (N,3,3) arrays, quaternion algebra on columns);
  for the other kernels the independent reference of :mod:`spatialgen.references`;
* ``scipy``: ``scipy.spatial.transform.Rotation``, where installed (QV kernels);
* ``store floor``: the same copy by a plain loop of ordinary stores, as a
  kernel writes its outputs (memcpy's large copies use non-temporal stores);
* ``floor``: the bandwidth floor, copying the kernel's bytes with its pattern:
  ``memcpy`` of as many bytes as the kernel writes from a buffer as large as
  its inputs, then a read of the rest of that buffer (or a ``memset`` of the
  rest of the output when it writes more than it reads).

Each figure is the median of ``repeats`` samples; a figure whose samples spread
(interquartile range over median) by more than ``NOISY`` is flagged ``~``.

    python scripts/bench.py [--n 1000,1000000] [--repeats 9] [--out DIR] [--ops a,b]
"""

from __future__ import annotations

import argparse
import ctypes
import functools
import math
import os
import statistics
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from spatialgen import cbatch
from spatialgen.pipeline import default_operations
from spatialgen.spec import HT, QV, Mat34, Operation, Quat4, Scalar

NOISY = 0.10
DEFAULT_N = (1_000, 1_000_000)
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

HELPER_C = r"""
#define _POSIX_C_SOURCE 199309L
#include <stddef.h>
#include <stdint.h>
#include <string.h>
#include <time.h>

typedef ptrdiff_t sg_i;
typedef void (*sg_fn)(void); /* any function; cast back to its type to call it */
typedef void (*sg_b11)(sg_i, const void *, sg_i, void *, sg_i);
typedef void (*sg_b21)(sg_i, const void *, sg_i, const void *, sg_i, void *, sg_i);
typedef void (*sg_b31)(sg_i, const void *, sg_i, const void *, sg_i, const void *, sg_i,
                       void *, sg_i);
typedef void (*sg_b12)(sg_i, const void *, sg_i, void *, sg_i, void *, sg_i);
typedef void (*sg_b22)(sg_i, const void *, sg_i, const void *, sg_i, void *, sg_i, void *, sg_i);

static double sg_now(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

/* Seconds for `calls` calls of a batch function with `nin` inputs and `nout` outputs. */
double sg_time_batch(sg_fn fn, int nin, int nout, sg_i n, void **p, const sg_i *s, long calls)
{
    double t0 = sg_now();
    for (long c = 0; c < calls; ++c) {
        switch (nin * 10 + nout) {
        case 11: ((sg_b11)fn)(n, p[0], s[0], p[1], s[1]); break;
        case 21: ((sg_b21)fn)(n, p[0], s[0], p[1], s[1], p[2], s[2]); break;
        case 31: ((sg_b31)fn)(n, p[0], s[0], p[1], s[1], p[2], s[2], p[3], s[3]); break;
        case 12: ((sg_b12)fn)(n, p[0], s[0], p[1], s[1], p[2], s[2]); break;
        case 22: ((sg_b22)fn)(n, p[0], s[0], p[1], s[1], p[2], s[2], p[3], s[3]); break;
        default: return -1.0;
        }
    }
    return sg_now() - t0;
}

/* The same bytes copied by a plain loop of ordinary stores, as a kernel stores its
   outputs: glibc's memcpy switches to non-temporal stores for large copies, which
   skip reading the destination into the cache first; a kernel's stores do not. */
__attribute__((optimize("no-tree-loop-distribute-patterns")))
static void sg_store_copy(void *dst, const void *src, size_t nbytes)
{
    double *restrict d = dst;
    const double *restrict s = src;
    for (size_t i = 0; i < nbytes / 8; ++i) d[i] = s[i];
}

/* The bandwidth floor: read `nread` bytes of src and write `nwrite` bytes of dst,
   copying with memcpy or (`stores`) with ordinary stores. */
static uint64_t sg_sink;
double sg_time_floor(const void *src, size_t nread, void *dst, size_t nwrite, long calls,
                     int stores)
{
    double t0 = sg_now();
    for (long c = 0; c < calls; ++c) {
        size_t copied = nread < nwrite ? nread : nwrite;
        if (stores) sg_store_copy(dst, src, copied);
        else memcpy(dst, src, copied);
        const uint64_t *rest = (const uint64_t *)src + copied / 8;
        uint64_t x = 0;
        for (size_t i = 0; i < (nread - copied) / 8; ++i) x ^= rest[i];
        sg_sink ^= x;
        if (nwrite > copied) memset((char *)dst + copied, 0, nwrite - copied);
    }
    return sg_now() - t0;
}

/* ---- straightforward hand-written loops over contiguous (n, size) arrays ---- */

void hand_ht_apply(sg_i n, const double *T, sg_i sT, const double *v, sg_i sv, double *out,
                   sg_i so)
{
    (void)sT; (void)sv; (void)so;
    for (sg_i i = 0; i < n; ++i) {
        const double *t = T + 9 * i, *x = v + 3 * i;
        double *o = out + 3 * i;
        const double nx = t[1] * t[5] - t[2] * t[4];
        const double ny = t[2] * t[3] - t[0] * t[5];
        const double nz = t[0] * t[4] - t[1] * t[3];
        o[0] = nx * x[0] + t[0] * x[1] + t[3] * x[2] + t[6];
        o[1] = ny * x[0] + t[1] * x[1] + t[4] * x[2] + t[7];
        o[2] = nz * x[0] + t[2] * x[1] + t[5] * x[2] + t[8];
    }
}

void hand_ht_compose(sg_i n, const double *T, sg_i sT, const double *U, sg_i sU, double *out,
                     sg_i so)
{
    (void)sT; (void)sU; (void)so;
    for (sg_i i = 0; i < n; ++i) {
        const double *a = T + 9 * i, *b = U + 9 * i;
        double *o = out + 9 * i;
        const double R[3][3] = {
            {a[1] * a[5] - a[2] * a[4], a[0], a[3]},
            {a[2] * a[3] - a[0] * a[5], a[1], a[4]},
            {a[0] * a[4] - a[1] * a[3], a[2], a[5]},
        };
        for (int r = 0; r < 3; ++r) {
            o[r] = R[r][0] * b[0] + R[r][1] * b[1] + R[r][2] * b[2];      /* R o_b */
            o[3 + r] = R[r][0] * b[3] + R[r][1] * b[4] + R[r][2] * b[5];  /* R a_b */
            o[6 + r] = R[r][0] * b[6] + R[r][1] * b[7] + R[r][2] * b[8] + a[6 + r];
        }
    }
}

void hand_ht_inverse(sg_i n, const double *T, sg_i sT, double *out, sg_i so)
{
    (void)sT; (void)so;
    for (sg_i i = 0; i < n; ++i) {
        const double *t = T + 9 * i;
        double *o = out + 9 * i;
        const double nx = t[1] * t[5] - t[2] * t[4];
        const double ny = t[2] * t[3] - t[0] * t[5];
        const double nz = t[0] * t[4] - t[1] * t[3];
        /* R^T = [n o a]^T: its o column is (n.y, o.y, a.y), its a column (n.z, o.z, a.z) */
        o[0] = ny; o[1] = t[1]; o[2] = t[4];
        o[3] = nz; o[4] = t[2]; o[5] = t[5];
        o[6] = -(nx * t[6] + ny * t[7] + nz * t[8]);
        o[7] = -(t[0] * t[6] + t[1] * t[7] + t[2] * t[8]);
        o[8] = -(t[3] * t[6] + t[4] * t[7] + t[5] * t[8]);
    }
}

/* q v q* for a unit q = (s, u): v + 2 s (u x v) + 2 u x (u x v) */
static void sg_rotate(const double *q, const double *v, double *o)
{
    const double cx = q[2] * v[2] - q[3] * v[1];
    const double cy = q[3] * v[0] - q[1] * v[2];
    const double cz = q[1] * v[1] - q[2] * v[0];
    const double dx = q[2] * cz - q[3] * cy;
    const double dy = q[3] * cx - q[1] * cz;
    const double dz = q[1] * cy - q[2] * cx;
    o[0] = v[0] + 2.0 * (q[0] * cx + dx);
    o[1] = v[1] + 2.0 * (q[0] * cy + dy);
    o[2] = v[2] + 2.0 * (q[0] * cz + dz);
}

void hand_qv_apply(sg_i n, const double *T, sg_i sT, const double *v, sg_i sv, double *out,
                   sg_i so)
{
    (void)sT; (void)sv; (void)so;
    for (sg_i i = 0; i < n; ++i) {
        const double *t = T + 7 * i;
        double *o = out + 3 * i;
        sg_rotate(t, v + 3 * i, o);
        o[0] += t[4]; o[1] += t[5]; o[2] += t[6];
    }
}

void hand_qv_compose(sg_i n, const double *A, sg_i sA, const double *B, sg_i sB, double *out,
                     sg_i so)
{
    (void)sA; (void)sB; (void)so;
    for (sg_i i = 0; i < n; ++i) {
        const double *a = A + 7 * i, *b = B + 7 * i;
        double *o = out + 7 * i;
        o[0] = a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3];
        o[1] = a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2];
        o[2] = a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1];
        o[3] = a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0];
        sg_rotate(a, b + 4, o + 4);
        o[4] += a[4]; o[5] += a[5]; o[6] += a[6];
    }
}

void hand_qv_inverse(sg_i n, const double *A, sg_i sA, double *out, sg_i so)
{
    (void)sA; (void)so;
    for (sg_i i = 0; i < n; ++i) {
        const double *a = A + 7 * i;
        double *o = out + 7 * i;
        const double c[4] = {a[0], -a[1], -a[2], -a[3]};
        double p[3];
        sg_rotate(c, a + 4, p);
        o[0] = c[0]; o[1] = c[1]; o[2] = c[2]; o[3] = c[3];
        o[4] = -p[0]; o[5] = -p[1]; o[6] = -p[2];
    }
}
"""

HAND = ("ht_apply", "ht_compose", "ht_inverse", "qv_apply", "qv_compose", "qv_inverse")


# ---- numpy and scipy baselines -----------------------------------------------------------------


def _quat_mul_cols(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    s1, x1, y1, z1 = a[:, 0], a[:, 1], a[:, 2], a[:, 3]
    s2, x2, y2, z2 = b[:, 0], b[:, 1], b[:, 2], b[:, 3]
    return np.stack([
        s1 * s2 - x1 * x2 - y1 * y2 - z1 * z2,
        s1 * x2 + x1 * s2 + y1 * z2 - z1 * y2,
        s1 * y2 - x1 * z2 + y1 * s2 + z1 * x2,
        s1 * z2 + x1 * y2 - y1 * x2 + z1 * s2,
    ], axis=1)  # fmt: skip


def _rotate_cols(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    u = q[:, 1:4]
    c = np.cross(u, v)
    return v + 2.0 * (q[:, :1] * c + np.cross(u, c))


def _rotate_matrix(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Through the (N,3,3) rotation matrix, as many users do."""
    s, x, y, z = q[:, :4].T
    R = np.empty((len(q), 3, 3))
    R[:, 0, 0] = 1 - 2 * (y * y + z * z)
    R[:, 0, 1] = 2 * (x * y - s * z)
    R[:, 0, 2] = 2 * (x * z + s * y)
    R[:, 1, 0] = 2 * (x * y + s * z)
    R[:, 1, 1] = 1 - 2 * (x * x + z * z)
    R[:, 1, 2] = 2 * (y * z - s * x)
    R[:, 2, 0] = 2 * (x * z - s * y)
    R[:, 2, 1] = 2 * (y * z + s * x)
    R[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return np.einsum("nij,nj->ni", R, v)


@dataclass
class Baseline:
    label: str
    setup: Callable[[dict[str, np.ndarray]], Any]  # the kernel's inputs -> prepared data
    run: Callable[[Any], Any]


def _ht_mats(inputs: dict[str, np.ndarray]) -> tuple[np.ndarray, ...]:
    from spatialgen.references import _homogeneous

    return tuple(_homogeneous(inputs[k]) for k in inputs if inputs[k].shape[1] == 9)


def numpy_baselines(name: str) -> list[Baseline]:
    """Vectorized numpy codes for ``name``; [] where there are none but the reference."""
    b: list[Baseline] = []
    if name == "ht_apply":

        def setup_apply(x: dict[str, np.ndarray]) -> Any:
            (M,) = _ht_mats({"T": x["T"]})
            R, p = np.ascontiguousarray(M[:, :3, :3]), np.ascontiguousarray(M[:, :3, 3])
            v4 = np.hstack([x["v"], np.ones((len(x["v"]), 1))])
            return M, R, p, x["v"], v4, np.empty((len(M), 3)), np.empty((len(M), 4, 1))

        b.append(Baseline("einsum (N,3,3)", setup_apply,
                          lambda d: np.add(np.einsum("nij,nj->ni", d[1], d[3]), d[2], out=d[5])))
        b.append(Baseline("matmul (N,3,3)", setup_apply,
                          lambda d: np.add(np.matmul(d[1], d[3][:, :, None])[:, :, 0], d[2],
                                           out=d[5])))
        b.append(Baseline("matmul (N,4,4)", setup_apply,
                          lambda d: np.matmul(d[0], d[4][:, :, None], out=d[6])))
    elif name == "ht_compose":

        def setup_compose(x: dict[str, np.ndarray]) -> Any:
            A, B = _ht_mats(x)
            return A, B, np.empty_like(A)

        b.append(Baseline("matmul (N,4,4)", setup_compose,
                          lambda d: np.matmul(d[0], d[1], out=d[2])))  # fmt: skip
        b.append(Baseline("einsum (N,4,4)", setup_compose,
                          lambda d: np.einsum("nij,njk->nik", d[0], d[1], out=d[2])))

        def setup_rp(x: dict[str, np.ndarray]) -> Any:
            A, B = _ht_mats(x)
            return (np.ascontiguousarray(A[:, :3, :3]), np.ascontiguousarray(A[:, :3, 3]),
                    np.ascontiguousarray(B[:, :3, :3]), np.ascontiguousarray(B[:, :3, 3]),
                    np.empty((len(A), 3, 3)), np.empty((len(A), 3)))  # fmt: skip

        def run_rp(d: Any) -> Any:
            np.matmul(d[0], d[2], out=d[4])
            return np.add(np.einsum("nij,nj->ni", d[0], d[3]), d[1], out=d[5])

        b.append(Baseline("matmul (N,3,3) + p", setup_rp, run_rp))
    elif name == "ht_inverse":

        def setup_inv(x: dict[str, np.ndarray]) -> Any:
            (M,) = _ht_mats(x)
            return (M, np.ascontiguousarray(M[:, :3, :3]), np.ascontiguousarray(M[:, :3, 3]),
                    np.zeros_like(M))  # fmt: skip

        def run_inv(d: Any) -> Any:
            out = d[3]
            Rt = np.swapaxes(d[1], 1, 2)
            out[:, :3, :3] = Rt
            out[:, :3, 3] = -np.einsum("nij,nj->ni", Rt, d[2])
            out[:, 3, 3] = 1.0
            return out

        b.append(Baseline("transpose + einsum (N,4,4)", setup_inv, run_inv))
        b.append(Baseline("np.linalg.inv (N,4,4)", setup_inv, lambda d: np.linalg.inv(d[0])))
    elif name == "qv_apply":
        ident = lambda x: (x["T"], x["v"])  # noqa: E731
        b.append(Baseline("quaternion algebra (cross)", ident,
                          lambda d: _rotate_cols(d[0], d[1]) + d[0][:, 4:]))
        b.append(Baseline("via (N,3,3) matrix", ident,
                          lambda d: _rotate_matrix(d[0], d[1]) + d[0][:, 4:]))
    elif name == "qv_compose":
        ident = lambda x: (x["A"], x["B"])  # noqa: E731
        b.append(Baseline("quaternion algebra (cross)", ident, lambda d: np.hstack(
            [_quat_mul_cols(d[0], d[1]), _rotate_cols(d[0], d[1][:, 4:]) + d[0][:, 4:]])))
    elif name == "qv_inverse":
        ident1: Callable[[Any], Any] = lambda x: (x["A"],)  # noqa: E731

        def run_qinv(d: Any) -> Any:
            c = d[0][:, :4] * np.array([1.0, -1.0, -1.0, -1.0])
            return np.hstack([c, -_rotate_cols(c, d[0][:, 4:])])

        b.append(Baseline("quaternion algebra (cross)", ident1, run_qinv))
    elif name == "quat_mul":
        b.append(Baseline("quaternion algebra", lambda x: (x["q"], x["r"]),
                          lambda d: _quat_mul_cols(d[0], d[1])))
    elif name == "quat_rotate":
        b.append(Baseline("quaternion algebra (cross)", lambda x: (x["q"], x["v"]),
                          lambda d: _rotate_cols(d[0], d[1])))
    elif name == "quat_normalize":
        b.append(Baseline("q / norm", lambda x: (x["q"],),
                          lambda d: d[0] / np.linalg.norm(d[0], axis=1, keepdims=True)))
    return b


def scipy_baselines(name: str) -> list[Baseline]:
    try:
        from scipy.spatial.transform import Rotation
    except ImportError:
        return []

    def rot(a: np.ndarray) -> Any:
        return Rotation.from_quat(a[:, [1, 2, 3, 0]])  # scipy is scalar last

    if name == "qv_apply":
        return [Baseline("Rotation.apply", lambda x: (rot(x["T"]), x["T"][:, 4:], x["v"]),
                         lambda d: d[0].apply(d[2]) + d[1])]
    if name == "quat_rotate":
        return [Baseline("Rotation.apply", lambda x: (rot(x["q"]), x["v"]),
                         lambda d: d[0].apply(d[1]))]
    if name == "qv_compose":
        return [Baseline("Rotation * + apply",
                         lambda x: (rot(x["A"]), rot(x["B"]), x["A"][:, 4:], x["B"][:, 4:]),
                         lambda d: (d[0] * d[1], d[0].apply(d[3]) + d[2]))]
    if name == "quat_mul":
        return [Baseline("Rotation *", lambda x: (rot(x["q"]), rot(x["r"])),
                         lambda d: d[0] * d[1])]
    if name == "qv_inverse":
        def run(d: Any) -> Any:
            inv = d[0].inv()
            return inv, -inv.apply(d[1])

        return [Baseline("Rotation.inv + apply", lambda x: (rot(x["A"]), x["A"][:, 4:]), run)]
    if name == "ht_apply":  # the rotation matrix as scipy holds it
        return [Baseline("Rotation.apply (from matrix)",
                         lambda x: (Rotation.from_matrix(_ht_mats({"T": x["T"]})[0][:, :3, :3]),
                                    x["T"][:, 6:], x["v"]),
                         lambda d: d[0].apply(d[2]) + d[1])]  # fmt: skip
    return []


# ---- measuring -------------------------------------------------------------------------------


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


def make_inputs(op: Operation, n: int, dtype: type = np.float64) -> dict[str, np.ndarray]:
    """Valid inputs of the kernel's layouts: unit quaternions and rotations,
    unit axes, angles."""
    rng = np.random.default_rng(len(op.name) + n)
    out: dict[str, np.ndarray] = {}
    for port in op.inputs:
        size = port.layout.size
        if port.layout in (QV, Quat4, HT, Mat34):
            q = rng.normal(size=(n, 4))
            q /= np.linalg.norm(q, axis=1, keepdims=True)
            p = rng.normal(size=(n, 3))
            from spatialgen.verify import rotation_matrices

            R = rotation_matrices(q)
            if port.layout == QV:
                x = np.hstack([q, p])
            elif port.layout == Quat4:
                x = q
            elif port.layout == HT:
                x = np.hstack([R[:, :, 1], R[:, :, 2], p])
            else:
                x = np.concatenate([R, p[:, :, None]], axis=2).reshape(n, 12)
        elif port.layout == Scalar:
            x = rng.uniform(-np.pi, np.pi, size=(n, 1))
        else:
            x = rng.normal(size=(n, size))
            if size == 3 and port.name == "k":
                x /= np.linalg.norm(x, axis=1, keepdims=True)
        out[port.name] = np.ascontiguousarray(x, dtype=dtype)
    return out


class Harness:
    """The C library (generated kernels + the helper) and the timers over it."""

    def __init__(self, workdir: Path, flags: Sequence[str] = cbatch.FLAGS) -> None:
        helper = workdir / "bench_helper.c"
        helper.write_text(HELPER_C)
        path = cbatch.compile_library(workdir, flags=flags, extra_sources=[helper])
        self.lib = ctypes.CDLL(str(path))
        self.lib.sg_time_batch.restype = ctypes.c_double
        self.lib.sg_time_batch.argtypes = [
            ctypes.c_void_p, ctypes.c_int, ctypes.c_int, ctypes.c_ssize_t,
            ctypes.POINTER(ctypes.c_void_p), ctypes.POINTER(ctypes.c_ssize_t), ctypes.c_long,
        ]  # fmt: skip
        self.lib.sg_time_floor.restype = ctypes.c_double
        self.lib.sg_time_floor.argtypes = [
            ctypes.c_void_p, ctypes.c_size_t, ctypes.c_void_p, ctypes.c_size_t, ctypes.c_long,
            ctypes.c_int,
        ]  # fmt: skip

    def batch_timer(
        self, symbol: str, arrays: Sequence[np.ndarray], nin: int
    ) -> Callable[[int], float]:
        fn = ctypes.cast(getattr(self.lib, symbol), ctypes.c_void_p)
        n = len(arrays[-1])
        ptrs = (ctypes.c_void_p * len(arrays))(*[a.ctypes.data for a in arrays])
        strides = (ctypes.c_ssize_t * len(arrays))(*[a.shape[1] for a in arrays])
        nout = len(arrays) - nin

        def timer(calls: int) -> float:
            t = self.lib.sg_time_batch(fn, nin, nout, n, ptrs, strides, calls)
            if t < 0:
                raise ValueError(f"{symbol}: {nin} inputs, {nout} outputs not timed")
            return t

        return timer

    def floor_timer(self, nread: int, nwrite: int, stores: bool = False) -> Callable[[int], float]:
        """The copy floor: memcpy, or with ``stores`` a loop of ordinary stores."""
        src = np.ones(max(nread, 8) // 8)
        dst = np.empty(max(nwrite, 8) // 8)
        floor = self.lib.sg_time_floor

        def timer(calls: int) -> float:
            return floor(src.ctypes.data, nread, dst.ctypes.data, nwrite, calls, int(stores))

        return timer


def _values(x: dict[str, np.ndarray]) -> list[np.ndarray]:
    return list(x.values())


def _star(fn: Callable[..., Any], args: Sequence[Any]) -> Any:
    return fn(*args)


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

    inputs = make_inputs(op, n, dtype)
    ins = [inputs[p.name] for p in op.inputs]
    outs: list[np.ndarray] = [np.empty((n, p.layout.size), dtype=dtype) for p in op.outputs]
    suffix = "_f32" if dtype == np.float32 else ""
    nread = sum(a.nbytes for a in ins)
    nwrite = sum(a.nbytes for a in outs)
    timers: dict[str, Callable[[int], float]] = {
        "C": harness.batch_timer(f"{op.name}_batch{suffix}", [*ins, *outs], len(ins)),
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
        for column, baselines in (("numpy", numpy_baselines(op.name)),
                                  ("scipy", scipy_baselines(op.name))):  # fmt: skip
            if column == "numpy" and not baselines:
                from spatialgen.references import REFERENCES

                if op.name in REFERENCES:
                    ref = REFERENCES[op.name]
                    baselines = [Baseline("reference", _values, functools.partial(_star, ref))]
            # the fastest variant, chosen on a short trial, is the one measured
            best, best_t = None, math.inf
            for bl in baselines:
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


# ---- reporting -------------------------------------------------------------------------------

COLUMNS = ("C", "numba", "hand C", "numpy", "scipy", "floor", "store floor")


def _fmt(x: float) -> str:
    return "-" if not math.isfinite(x) else f"{x:.2f}"


def table_markdown(rows: Sequence[Row], title: str) -> str:
    head = ["kernel", "N", "B/elem", *(f"{c} ns" for c in COLUMNS),
            "C/floor", "numba/floor", "C/store floor", "numba/store floor", "C/hand", "numba/C",
            "numpy/C", "numpy/numba"]  # fmt: skip
    lines = [f"### {title}", "", "| " + " | ".join(head) + " |",
             "|" + "---|" * len(head)]  # fmt: skip
    for r in rows:
        cells = [f"`{r.kernel}`", f"{r.n:,}", str(r.bytes_per_element)]
        cells += [r.figures[c].text() if c in r.figures else "-" for c in COLUMNS]
        cells += [_fmt(r.ratio("C", "floor")), _fmt(r.ratio("numba", "floor")),
                  _fmt(r.ratio("C", "store floor")), _fmt(r.ratio("numba", "store floor")),
                  _fmt(r.ratio("C", "hand C")), _fmt(r.ratio("numba", "C")),
                  _fmt(r.ratio("numpy", "C")), _fmt(r.ratio("numpy", "numba"))]  # fmt: skip
        lines.append("| " + " | ".join(cells) + " |")
    lines.append("")
    lines.append(f"`~`: samples spread by more than {NOISY:.0%} (interquartile range / median).")
    winners = sorted({(r.kernel, c, lab) for r in rows for c, lab in r.labels.items()})
    if winners:
        lines.append("")
        lines.append("Baselines measured (the fastest variant on a trial run): " + "; ".join(
            f"`{k}` {c}: {lab}" for k, c, lab in winners) + ".")
    return "\n".join(lines) + "\n"


def paper_ratio(key: tuple[str, bool]) -> float:
    """The paper's HT/QV ratio of operation counts (mul + add + sqrt) for a summary row."""
    from spatialgen.paper import paper_tables

    for row in paper_tables()["summary"]:
        if (row["operation"], row["normalized"]) == key:
            ops = lambda f: f["mul"] + f["add"] + f["sqrt"]  # noqa: E731
            return ops(row["ht"]) / ops(row["qv"])
    return math.nan


def htqv_markdown(rows: Sequence[Row]) -> str:
    by = {(r.kernel, r.n): r for r in rows}
    ns = sorted({r.n for r in rows})
    head = ["operation", "paper HT/QV ops"] + [
        f"{impl} N={n:,}" for n in ns for impl in ("C", "numba")
    ]
    lines = ["### HT/QV: measured time ratio beside the paper's operation-count ratio", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]  # fmt: skip
    for label, ht, qv, key in PAIRS:
        cells = [label, _fmt(paper_ratio(key))]
        for n in ns:
            for impl in ("C", "numba"):
                a, b = by.get((ht, n)), by.get((qv, n))
                if a is None or b is None:
                    cells.append("-")
                else:
                    cells.append(_fmt(a.figures[impl].median / b.figures[impl].median))
        lines.append("| " + " | ".join(cells) + " |")
    lines.append("")
    lines.append("Operation counts are mul + add + sqrt of the paper's Sec. 4.4 table; a ratio "
                 "above 1 favours QV.")  # fmt: skip
    return "\n".join(lines) + "\n"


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
        parts.append(f'<rect x="{10}" y="{top + 14 * i}" width="10" height="10" '
                     f'fill="{colours[c]}"/><text x="24" y="{top + 14 * i + 9}">{c}</text>')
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


# ---- the command -----------------------------------------------------------------------------


def run(
    ops: Sequence[Operation], ns: Sequence[int], repeats: int, out: Path,
    sample_seconds: float = 0.02, echo: Callable[[str], None] = print,
) -> list[Row]:  # fmt: skip
    out.mkdir(parents=True, exist_ok=True)
    rows: list[Row] = []
    with tempfile.TemporaryDirectory() as tmp:
        harness = Harness(Path(tmp))
        for n in ns:
            for op in ops:
                row = measure_kernel(harness, op, n, repeats, sample_seconds)
                rows.append(row)
                echo(f"  {op.name:24s} N={n:<9,} C {row.figures['C'].text():>7} ns  numba "
                     f"{row.figures['numba'].text():>7} ns  floor {row.figures['floor'].text():>7}"
                     " ns")  # fmt: skip
    text = ["# spatialgen benchmark", "",
            f"Machine: {os.cpu_count()} cores; C flags `{' '.join(cbatch.FLAGS)}`; "
            f"numpy {np.__version__}; {repeats} samples per figure (median). "
            "Nanoseconds per element, float64, one thread.", ""]  # fmt: skip
    for n in ns:
        text.append(table_markdown([r for r in rows if r.n == n], f"N = {n:,}"))
    text.append(htqv_markdown(rows))
    report = "\n".join(text)
    (out / "bench.md").write_text(report)
    chart = write_chart(rows, out)
    echo(report)
    echo(f"written: {out / 'bench.md'}, {chart}")
    return rows


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="spatialgen bench", description=__doc__.split("\n")[0])
    parser.add_argument("--n", default=",".join(map(str, DEFAULT_N)),
                        help="comma-separated element counts (default: 1000,1000000)")  # fmt: skip
    parser.add_argument("--repeats", type=int, default=9, help="samples per figure (median)")
    parser.add_argument("--sample-seconds", type=float, default=0.02,
                        help="minimum duration of one sample")  # fmt: skip
    parser.add_argument("--ops", default=None, help="comma-separated kernels (default: all)")
    parser.add_argument("--out", type=Path, default=Path("bench"), help="folder for the report")
    args = parser.parse_args(argv)
    try:
        ns = [int(x) for x in args.n.split(",") if x]
    except ValueError:
        print(f"spatialgen bench: --n {args.n!r} is not a list of integers", file=sys.stderr)
        return 2
    available = default_operations()
    names = args.ops.split(",") if args.ops else list(available)
    unknown = [x for x in names if x not in available]
    if unknown or not ns or min(ns) < 1 or args.repeats < 1:
        what = f"unknown kernel {', '.join(unknown)}" if unknown else "bad --n or --repeats"
        print(f"spatialgen bench: {what}", file=sys.stderr)
        return 2
    run([available[x] for x in names], ns, args.repeats, args.out, args.sample_seconds)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
