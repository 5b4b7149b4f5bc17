"""The one interpreter of the IR: what each instruction computes, on numpy arrays,
with the semantics of the C target (``fmax``/``fmin`` ignore a NaN, a comparison
gives 1.0 or 0.0, IEEE 754 division, ``fma`` rounded once), and a whole kernel
evaluated in one precision.

    OPERATIONS {Op: numpy function}
    evaluate(kernel, inputs {port: (n, size)}, dtype) -> {port: (n, size)}

The schedule simulator computes each issued instruction with :data:`OPERATIONS`.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable, Mapping
from fractions import Fraction

import numpy as np

from spatialgen.ir import Input, Kernel, Op, Operand, Temp

Array = np.ndarray


def _select(c: Array, a: Array, b: Array) -> Array:
    return np.where(c != 0.0, a, b)


def _truth(x: Array) -> Array:
    return x.astype(np.float64) if x.dtype == bool else x


def _round_to_odd(x: Fraction) -> float:
    """The double nearest ``x`` if ``x`` is one, else of the two doubles around ``x``
    the one whose last significand bit is 1: rounding that to float32 rounds ``x``
    correctly (53 >= 24 + 2 bits), which rounding twice to nearest does not."""
    d = float(x)
    if Fraction(d) == x:
        return d
    other = math.nextafter(d, math.inf if Fraction(d) < x else -math.inf)
    (bits,) = struct.unpack("<q", struct.pack("<d", d))
    return other if bits & 1 == 0 else d


def _fma1(a: float, b: float, c: float, single: bool) -> float:
    """``a*b + c`` rounded once, to double or (``single``) to float32."""
    if not (math.isfinite(a) and math.isfinite(b)):
        return a * b + c  # an infinite or NaN product propagates as in the fused operation
    if not math.isfinite(c):
        return c  # an infinite or NaN addend is the result of a finite product
    exact = Fraction(a) * Fraction(b) + Fraction(c)
    if exact == 0:  # the sign of an exact zero follows the unfused sum's rules
        return a * b + c
    try:
        return float(np.float32(_round_to_odd(exact))) if single else float(exact)
    except OverflowError:
        return math.inf if exact > 0 else -math.inf


def _fma(a: Array, b: Array, c: Array) -> Array:
    """C99's ``fma``/``fmaf`` elementwise, exactly (numpy has none): slow, for the
    interpreter's checks of the FMA form."""
    a, b, c = np.broadcast_arrays(a, b, c)
    dtype = np.result_type(a, b, c)
    single = dtype == np.float32
    with np.errstate(over="ignore"):
        values = [_fma1(float(x), float(y), float(z), single)
                  for x, y, z in zip(a.ravel(), b.ravel(), c.ravel(), strict=True)]  # fmt: skip
    return np.asarray(values, dtype=np.float64).astype(dtype).reshape(a.shape)


OPERATIONS: dict[Op, Callable[..., Array]] = {
    Op.ADD: np.add,
    Op.SUB: np.subtract,
    Op.MUL: np.multiply,
    Op.DIV: np.divide,
    Op.SCALE: np.multiply,
    Op.SQRT: np.sqrt,
    Op.SIN: np.sin,
    Op.COS: np.cos,
    Op.ATAN2: np.arctan2,
    Op.GT: lambda a, b: _truth(np.greater(a, b)),
    Op.GE: lambda a, b: _truth(np.greater_equal(a, b)),
    Op.AND: lambda a, b: _truth((a != 0.0) & (b != 0.0)),
    Op.SELECT: _select,
    Op.MAX: np.fmax,
    Op.MIN: np.fmin,
    Op.ABS: np.abs,
    Op.COPYSIGN: np.copysign,
    Op.FMA: _fma,
}


def evaluate(
    kernel: Kernel, inputs: Mapping[str, Array], dtype: type = np.float64
) -> dict[str, Array]:
    """Run ``kernel`` on ``(n, size)`` inputs, every value rounded to ``dtype``.

    Args:
        kernel: any kernel.
        inputs: an ``(n, size)`` array per input port.
        dtype: the precision of every value (np.float64 or np.float32).
    """
    env: dict[Temp, Array] = {}
    n = len(next(iter(inputs.values())))

    def value(a: Operand) -> Array:
        if isinstance(a, Input):
            return np.asarray(inputs[a.port])[:, a.index].astype(dtype)
        if isinstance(a, Temp):
            return env[a]
        return np.full(n, a, dtype=dtype)

    with np.errstate(all="ignore"):
        for ins in kernel.body:
            env[ins.dest] = OPERATIONS[ins.op](*[value(a) for a in ins.args]).astype(dtype)
        outs: dict[str, Array] = {
            p.name: np.zeros((n, p.layout.size), dtype) for p in kernel.outputs
        }
        for port, i, a in kernel.results:
            outs[port][:, i] = value(a)
    return outs
