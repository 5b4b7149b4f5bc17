"""The one interpreter of the IR: what each instruction computes, on numpy arrays,
with the semantics of the C target (``fmax``/``fmin`` ignore a NaN, a comparison
gives 1.0 or 0.0, IEEE 754 division), and a whole kernel evaluated in one
precision.

    OPERATIONS {Op: numpy function}
    evaluate(kernel, inputs {port: (n, size)}, dtype) -> {port: (n, size)}

The schedule simulator computes each issued instruction with :data:`OPERATIONS`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

import numpy as np

from spatialgen.ir import Input, Kernel, Op, Operand, Temp

Array = np.ndarray


def _select(c: Array, a: Array, b: Array) -> Array:
    return np.where(c != 0.0, a, b)


def _truth(x: Array) -> Array:
    return x.astype(np.float64) if x.dtype == bool else x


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
