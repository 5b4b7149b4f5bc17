"""The chains of the drift study, compiled by Numba from the kernels' own IR.

Each kernel is printed from the optimized IR that ``compile_operation`` returns,
the program every target prints, instruction for instruction: in float64 as
``spatialkernels.numba`` does, in float32 with float32 literals and ``np.sqrt``
as the ``_f32`` batched forms do. So a chain executes exactly the generated
kernels' operations, in either precision (a test checks bit-equality with
``spatialkernels.numba``).

    chain(rep, dtype)           -> a compiled loop (see :func:`_chain`)
    truth_chain()               -> the double-double quaternion product (random steps)
"""

from __future__ import annotations

import math
from collections.abc import Callable
from functools import cache
from typing import Any

import numba
import numpy as np

from spatialgen.catalogue import CATALOGUE
from spatialgen.corrections import CORRECTIONS
from spatialgen.ir import Input, Kernel, Op, Operand, Temp
from spatialgen.pipeline import compile_operation
from spatialgen.spec import Operation

_JIT = numba.njit(error_model="numpy")  # IEEE 754 as the generated kernels

# Representation -> (compose, paper's normalization, first-order correction).
KERNELS: dict[str, tuple[str, str, str]] = {
    "HT": ("ht_compose", "ht_normalize", "ht_normalize_first_order"),
    "QV": ("qv_compose", "quat_normalize", "quat_normalize_first_order"),
}
SIZES = {"HT": 9, "QV": 7, "R3": 9}


def _operand(a: Operand, f32: bool) -> str:
    if isinstance(a, Input):
        return f"{a.port}[{a.index}]"
    if isinstance(a, Temp):
        return f"t{a.id}"
    return f"_F({float(a)!r})" if f32 else f"({float(a)!r})"


def kernel_source(kernel: Kernel, f32: bool) -> str:
    """The kernel as a Python function over arrays, one statement per IR instruction."""
    binary = {Op.ADD: "+", Op.SUB: "-", Op.MUL: "*", Op.DIV: "/"}
    lines = []
    for ins in kernel.body:
        args = [_operand(a, f32) for a in ins.args]
        if ins.op in binary:
            rhs = f"{args[0]} {binary[ins.op]} {args[1]}"
        elif ins.op is Op.SCALE:
            negate = float(ins.args[1]) == -1.0  # type: ignore[arg-type]
            rhs = f"-{args[0]}" if negate else f"{args[1]} * {args[0]}"
        elif ins.op is Op.SQRT:
            rhs = f"{'np' if f32 else 'math'}.sqrt({args[0]})"
        else:
            raise ValueError(f"{kernel.name}: the drift study does not run {ins.op.value}")
        lines.append(f"    t{ins.dest.id} = {rhs}")
    lines += [f"    {port}[{i}] = {_operand(a, f32)}" for port, i, a in kernel.results]
    params = ", ".join(p.name for p in (*kernel.inputs, *kernel.outputs))
    return f"def {kernel.name}({params}):\n" + "\n".join(lines) + "\n"


def operation(name: str) -> Operation:
    """The declared operation ``name``, of the catalogue or of the corrections."""
    return CATALOGUE.get(name) or CORRECTIONS[name]


@cache
def jit_kernel(name: str, f32: bool) -> Any:
    """The compiled kernel ``name`` (catalogue or corrections) in one precision."""
    op = operation(name)
    namespace: dict[str, Any] = {"math": math, "np": np, "_F": np.float32}
    exec(kernel_source(compile_operation(op).kernel, f32), namespace)  # noqa: S102 - our IR
    return _JIT(namespace[name])


@_JIT
def _r3_compose(R: np.ndarray, S: np.ndarray, out: np.ndarray) -> None:
    # The control: a full 3x3 product R S, row-major, 27 mul, 18 add.
    for i in range(3):
        for j in range(3):
            out[3 * i + j] = (R[3 * i] * S[j] + R[3 * i + 1] * S[3 + j]) + R[3 * i + 2] * S[6 + j]


@_JIT
def _r3_copy(x: np.ndarray, out: np.ndarray) -> None:
    # The control is never renormalized; this fills the chain's normalization slots.
    out[:] = x


@_JIT
def _ht_defect(x: np.ndarray) -> float:
    o0, o1, o2 = float(x[0]), float(x[1]), float(x[2])
    a0, a1, a2 = float(x[3]), float(x[4]), float(x[5])
    oo = o0 * o0 + o1 * o1 + o2 * o2 - 1.0
    aa = a0 * a0 + a1 * a1 + a2 * a2 - 1.0
    oa = o0 * a0 + o1 * a1 + o2 * a2
    return max(abs(oo), abs(aa), abs(oa))


@_JIT
def _qv_defect(x: np.ndarray) -> float:
    s, u, v, w = float(x[0]), float(x[1]), float(x[2]), float(x[3])
    return abs(s * s + u * u + v * v + w * w - 1.0)


@_JIT
def _r3_defect(x: np.ndarray) -> float:
    worst = 0.0
    for i in range(3):
        for j in range(3):
            g = 0.0
            for m in range(3):
                g += float(x[3 * m + i]) * float(x[3 * m + j])
            worst = max(worst, abs(g - (1.0 if i == j else 0.0)))
    return worst


def _chain(compose: Any, first: Any, second: Any, defect: Any) -> Callable[..., int]:
    """A loop ``x <- x s`` (or ``s x`` with ``left``) over one chunk of steps.

    Renormalizes after global step g when ``k > 0`` and ``g % k == 0``, with
    ``first`` (mode 1, the paper's) or ``second`` (mode 2, the first-order
    correction). The orthonormality defect is taken after every step; at each
    checkpoint (global step numbers ``ckpt[c]``, ``c`` from ``c0``) the state,
    the defect and its running maximum are recorded. A defect that is not finite
    counts as infinite and ends the chain. Returns the next checkpoint index.
    """

    @_JIT
    def run(
        x: np.ndarray, steps: np.ndarray, start: int, count: int, k: int, mode: int,
        left: bool, ckpt: np.ndarray, c0: int, worst: np.ndarray, states: np.ndarray,
        now: np.ndarray, peak: np.ndarray,
    ) -> int:  # fmt: skip
        y = np.empty_like(x)
        m = steps.shape[0]
        c = c0
        for i in range(count):
            s = steps[i % m]
            if left:
                compose(s, x, y)
            else:
                compose(x, s, y)
            g = start + i + 1
            if k > 0 and g % k == 0:
                if mode == 1:
                    first(y, x)
                else:
                    second(y, x)
            else:
                x[:] = y
            e = defect(x)
            if not e < np.inf:
                e = np.inf
            worst[0] = max(worst[0], e)
            while c < ckpt.shape[0] and ckpt[c] == g:
                states[c, :] = x
                now[c] = e
                peak[c] = worst[0]
                c += 1
            if e == np.inf:
                break
        return c

    return run


@cache
def chain(rep: str, f32: bool) -> Callable[..., int]:
    """The compiled chain of representation ``rep`` (HT, QV, or R3, the control)."""
    if rep == "R3":
        return _chain(_r3_compose, _r3_copy, _r3_copy, _r3_defect)
    compose, paper, first_order = (jit_kernel(name, f32) for name in KERNELS[rep])
    return _chain(compose, paper, first_order, _ht_defect if rep == "HT" else _qv_defect)


# ---- the truth of random chains: a double-double quaternion product --------------------------


@_JIT
def _two_sum(a: float, b: float) -> tuple[float, float]:
    s = a + b
    bb = s - a
    return s, (a - (s - bb)) + (b - bb)


@_JIT
def _split(a: float) -> tuple[float, float]:
    t = 134217729.0 * a  # Dekker's split: 2^27 + 1
    hi = t - (t - a)
    return hi, a - hi


@_JIT
def _two_prod(a: float, b: float) -> tuple[float, float]:
    p = a * b
    ah, al = _split(a)
    bh, bl = _split(b)
    return p, ((ah * bh - p) + ah * bl + al * bh) + al * bl


@_JIT
def _dd_dot4(
    hi: np.ndarray, lo: np.ndarray, b: np.ndarray, sign: np.ndarray
) -> tuple[float, float]:
    # sum_j sign_j (hi_j + lo_j) b_j in double-double, b exact doubles.
    s, e = 0.0, 0.0
    for j in range(4):
        p, pe = _two_prod(hi[j], b[j] * sign[j])
        pe += lo[j] * b[j] * sign[j]
        s, se = _two_sum(s, p)
        e += se + pe
    return _two_sum(s, e)


# Row r of the Hamilton product q s: q dotted with the components of s, permuted and signed.
_PERM = np.array([[0, 1, 2, 3], [1, 0, 3, 2], [2, 3, 0, 1], [3, 2, 1, 0]])
_SIGN = np.array([[1.0, -1.0, -1.0, -1.0], [1.0, 1.0, 1.0, -1.0], [1.0, -1.0, 1.0, 1.0],
                  [1.0, 1.0, -1.0, 1.0]])  # fmt: skip


@_JIT
def truth_chain(
    hi: np.ndarray, lo: np.ndarray, steps: np.ndarray, start: int, ckpt: np.ndarray, c0: int,
    out: np.ndarray,
) -> int:  # fmt: skip
    """``q <- q s`` in double-double (about 1e-32 per step) over one chunk of float64
    steps ``s``; records ``q / |q|`` (float64) at the checkpoints. Returns the next
    checkpoint index."""
    nh = np.empty(4)
    nl = np.empty(4)
    b = np.empty(4)
    c = c0
    for i in range(steps.shape[0]):
        for r in range(4):
            for j in range(4):
                b[j] = steps[i, _PERM[r, j]]
            nh[r], nl[r] = _dd_dot4(hi, lo, b, _SIGN[r])
        hi[:] = nh
        lo[:] = nl
        g = start + i + 1
        while c < ckpt.shape[0] and ckpt[c] == g:
            q = hi + lo
            out[c, :] = q / math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
            c += 1
    return c
