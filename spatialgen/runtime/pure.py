"""What the pure-Python kernels need beyond ``math``: IEEE 754 division and square
root (NaN or inf, as in C and Numba, instead of an exception) and the check of
an argument before any element of it is touched."""

import math
from typing import Any


def div(a: float, b: float) -> float:
    """a / b with IEEE 754 semantics: a zero divisor gives inf or NaN, not an error."""
    if b != 0.0:
        return a / b
    if a != a or a == 0.0:
        return math.nan
    return math.copysign(math.inf, a) * math.copysign(1.0, b)


def sqrt(a: float) -> float:
    """math.sqrt, but NaN for a negative argument, as in C."""
    return math.sqrt(a) if a >= 0.0 else math.nan


def vector(x: Any, size: int) -> bool:
    """Whether ``x`` can hold a kernel's ``size`` values: a sequence of that length,
    or a one-dimensional array of floating-point values (an integer array would
    truncate what is written)."""
    dtype = getattr(x, "dtype", None)
    if dtype is not None and (dtype.kind != "f" or getattr(x, "ndim", 1) != 1):
        return False
    try:
        return len(x) == size
    except TypeError:  # a scalar, None: no length
        return False


def sign(x: Any) -> bool:
    """Whether ``x`` is exactly +1 or -1 (a boolean is not: ``True == 1.0``)."""
    return not isinstance(x, bool) and (x == 1.0 or x == -1.0)
