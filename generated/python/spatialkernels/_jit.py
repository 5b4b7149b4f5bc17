# Copied by spatialgen from spatialgen/runtime/jit.py.
# Do not edit: change the original and run `spatialgen build`.
"""What the Numba kernels need: the one decorator they are compiled with, the
check of an argument's type (decided when Numba compiles, so it costs nothing at
run time), and the lazy construction of the generalized ufuncs of ``batch``."""

from collections.abc import Callable, Mapping
from typing import Any

import numba
import numpy as np
from numba import types
from numba.extending import overload

# error_model="numpy": a division by zero gives inf or NaN, as in C. inline="always":
# Numba inlines a kernel into a user's @njit loop whatever its size; left to LLVM, a
# kernel that raises on bad arguments is no longer inlined (3x slower in a loop).
jit = numba.njit(cache=True, error_model="numpy", inline="always")

_TYPES = {"f64": "float64", "f32": "float32"}
VARIANTS = {
    "": ("f64", False),
    "_f32": ("f32", False),
    "_parallel": ("f64", True),
    "_f32_parallel": ("f32", True),
}


def vector(x: Any) -> bool:
    """Whether ``x`` is a one-dimensional float64 array (in Python: always; under
    Numba the answer is a constant of the argument's type)."""
    return True


@overload(vector)
def _vector(x):  # type: ignore[no-untyped-def] # numba: the typing and the lambdas' names must agree
    ok = isinstance(x, types.Array) and x.ndim == 1 and x.dtype == types.float64
    return (lambda x: True) if ok else (lambda x: False)


@jit
def sign(x: float) -> bool:
    """Whether ``x`` is exactly +1 or -1 (the arrays are float, so no boolean)."""
    return x == 1.0 or x == -1.0


class BatchKernel:
    """A gufunc whose output layouts no input has, called as if it had none:
    the shape templates Numba needs are supplied here."""

    def __init__(
        self, name: str, signature: str, gufunc: Any, templates: tuple[Any, ...], doc: str | None
    ) -> None:
        self.__name__ = name
        self.__doc__ = doc
        self.signature = signature
        self.gufunc = gufunc
        self._templates = templates

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        return self.gufunc(*args, *self._templates, **kwargs)

    def __repr__(self) -> str:
        return f"<batch kernel {self.__name__} {self.signature}>"


def build(
    kernels: Mapping[str, Any], keep: list[Any], name: str, dtype: str, parallel: bool
) -> Any:
    """The gufunc of kernel ``name`` in ``dtype`` ("f64" or "f32").

    Args:
        kernels: name -> (gufunc layout, public signature, float64 and float32
            element functions, sizes of the shape templates).
        keep: a list that keeps Numba's wrapper (which owns the machine code) alive.
        name: the kernel.
        dtype: "f64" or "f32".
        parallel: split the elements across threads.
    """
    layout, public, f64, f32, templates = kernels[name]
    nargs = layout.count("(")
    signature = f"void({', '.join([_TYPES[dtype] + '[:]'] * nargs)})"
    compiled = numba.guvectorize(
        [signature], layout, nopython=True, cache=True, target="parallel" if parallel else "cpu"
    )(f64 if dtype == "f64" else f32)
    # numpy's gufunc itself, without Numba's Python-level wrapper (1.4 us less per call)
    keep.append(compiled)
    gufunc = getattr(compiled, "ufunc", compiled)
    if not templates:
        return gufunc
    shapes = tuple(np.zeros(size, dtype=_TYPES[dtype]) for size in templates)
    suffix = "" if dtype == "f64" else "_f32"
    return BatchKernel(
        name + suffix + ("_parallel" if parallel else ""), public, gufunc, shapes, f64.__doc__
    )


def lazy_namespace(
    module_globals: dict[str, Any], kernels: Mapping[str, Any]
) -> tuple[list[str], Callable[[str], Any], Callable[[], list[str]]]:
    """``__all__``, ``__getattr__`` and ``__dir__`` for a module of gufuncs built
    (and cached on disk) the first time each is used."""
    keep: list[Any] = []
    names = [name + suffix for name in kernels for suffix in VARIANTS]

    def __getattr__(attr: str) -> Any:  # noqa: N807 - the module attribute hook
        for suffix in sorted(VARIANTS, key=len, reverse=True):
            name = attr[: len(attr) - len(suffix)] if suffix else attr
            if attr.endswith(suffix) and name in kernels:
                kernel = build(kernels, keep, name, *VARIANTS[suffix])
                module_globals[attr] = kernel
                return kernel
        raise AttributeError(f"module {module_globals['__name__']!r} has no attribute {attr!r}")

    def __dir__() -> list[str]:  # noqa: N807 - the module attribute hook
        return sorted(set(module_globals) | set(names))

    return names, __getattr__, __dir__
