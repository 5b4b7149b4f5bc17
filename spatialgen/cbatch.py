"""The generated C batch kernels from Python: a shared library built from
``<package>.c`` and ``<package>_batch.c`` (installed with ``spatialkernels``, or
the checkout's generated/c), loaded with ctypes, behind wrappers that check
every array before the call.

    lib = load()                         # the installed library, or compiled once per process
    out = lib.ht_apply(T, v)             # T (..., 9), v (..., 3) float64
    lib.qv_compose_f32(A, B, out=out32)  # float32 forms: the _f32 suffix

A wrapper takes the layouts a gufunc takes: each operand a numpy array of shape
``(..., size)`` of exactly the kernel's dtype (float64, or float32 for ``_f32``),
the leading axes broadcast together (a ``(size,)`` operand is one value for all);
outputs are allocated, or given with ``out=`` (a tuple for several outputs) of
the exact shape and dtype. 1-D and 2-D operands whose elements' values are
contiguous (rows may be strided or reversed, e.g. a column slice ``X[:, 2:11]``)
go to the C as they are, through one compiled call (:mod:`spatialgen.ccall`);
any other layout (Fortran order, 3-D, values strided within an element) is
copied first, and an output that overlaps an input is computed into a buffer
and copied, as numpy's ufuncs do. Anything else (another dtype, a shape that
does not broadcast, a read-only output or one whose elements overlap, two
outputs that overlap) raises TypeError or ValueError naming the layout
expected, before C is called.
"""

from __future__ import annotations

import ctypes
import functools
import importlib.machinery
import importlib.resources
import math
import os
import tempfile
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from spatialgen import ccall, toolchain
from spatialgen.errors import UserError
from spatialgen.pipeline import default_operations
from spatialgen.spec import Operation, Port

# The checkout's generated/c, where a source tree (or an editable install) has it.
GENERATED_C = Path(__file__).resolve().parents[1] / "generated" / "c"
PACKAGE = "spatialkernels"
# Strict and fast: the flags the benchmark's targets are stated for. -std=c99 turns
# contraction off, but GCC 12's basic-block vectorizer still fuses a multiply with
# an add/sub pair (vfmaddsub) under -march=native, so that a batch loop and its
# scalar kernel could differ in the last bit; -fno-tree-slp-vectorize stops that
# (no measurable cost here). Two flags change no value, only what the loop
# vectorizer may do: -fno-math-errno (sqrt of a negative need not set errno; else
# GCC keeps a branch to libm's sqrt for it, and no loop with a sqrt, every
# normalized kernel's, vectorizes) and -fno-trapping-math (a floating-point
# exception need not be raised where the scalar code would; else GCC does not
# if-convert a select whose operand it moved into a branch: qv_from_ht on AVX2).
FLAGS = (
    "-std=c99", "-O3", "-march=native", "-fno-tree-slp-vectorize", "-fno-math-errno",
    "-fno-trapping-math", "-Wall", "-Wextra", "-Wpedantic", "-Werror", "-shared", "-fPIC",
)  # fmt: skip

_c_ssize = ctypes.c_ssize_t
_c_ptr = ctypes.c_void_p


def generated_c_dir(package: str = PACKAGE) -> Path:
    """The folder of the committed kernels' C: the ``c/`` data of the installed
    package ``spatialkernels`` (a plain ``pip install``), else the checkout's generated/c.

    Raises:
        UserError: neither holds ``<package>_batch.c``.
    """
    try:
        installed = importlib.resources.files(PACKAGE) / "c"
    except ModuleNotFoundError:
        installed = None
    for folder in (installed, GENERATED_C):
        if isinstance(folder, Path) and (folder / f"{package}_batch.c").is_file():
            return folder
    raise UserError(
        f"the generated C ({package}_batch.c) is neither installed with {PACKAGE} nor in "
        f"{GENERATED_C}: reinstall spatialgen with `pip install .`, which ships it"
    )


def installed_library() -> Path | None:
    """The batch library a plain install (a wheel) compiled into ``spatialkernels``:
    the one compiled for AVX2 and FMA where it was built (x86-64) and this CPU runs
    it, else the portable one (also with ``SPATIALKERNELS_PORTABLE=1``); None in a
    checkout or an editable install, which compile their C at run time."""
    portable = _extension("_cbatch")
    if portable is None or os.environ.get("SPATIALKERNELS_PORTABLE", "") not in ("", "0"):
        return portable
    avx2 = _extension("_cbatch_avx2")
    if avx2 is not None and _installed(portable).spatialkernels_cpu_avx2_fma() == 1:
        return avx2
    return portable


def _extension(stem: str) -> Path | None:
    """``spatialkernels/<stem><extension suffix>``, if installed."""
    try:
        root = importlib.resources.files(PACKAGE)
    except ModuleNotFoundError:
        return None
    for suffix in importlib.machinery.EXTENSION_SUFFIXES:
        path = root / f"{stem}{suffix}"
        if isinstance(path, Path) and path.is_file():
            return path
    return None


def compile_library(
    out_dir: Path, source_dir: Path | None = None, package: str = PACKAGE,
    flags: Sequence[str] = FLAGS, openmp: bool = False, extra_sources: Iterable[Path] = (),
) -> Path:  # fmt: skip
    """Compile ``<package>.c`` and ``<package>_batch.c`` (and ``extra_sources``) into
    ``out_dir/lib<package>.so`` (``lib<package>_omp.so`` with ``openmp``).

    Args:
        out_dir: the folder the library is written to.
        source_dir: the folder of the generated C (default: :func:`generated_c_dir`).
        package: the build's package name, the stem of its C files.
        flags: the compiler's flags.
        openmp: compile the batch loops' OpenMP pragmas (``-fopenmp``).
        extra_sources: more C files linked into the library (the benchmark's harness).

    Raises:
        UserError: the C sources are missing, there is no C compiler, or the C does not compile.
    """
    if source_dir is None:
        source_dir = generated_c_dir(package)
    elif not (source_dir / f"{package}_batch.c").is_file():
        raise UserError(
            f"no {package}_batch.c in {source_dir}: pass the c/ folder of a build "
            "(`spatialgen build --out DIR` writes DIR/c)"
        )
    sources = [source_dir / f"{package}.c", source_dir / f"{package}_batch.c", *extra_sources]
    name = f"{package}{'_omp' if openmp else ''}"
    all_flags = [*flags, *(["-fopenmp"] if openmp else [])]
    return toolchain.compile_shared(sources, out_dir, name, all_flags, include_dirs=[source_dir])


def _describe(port: Port, dtype: np.dtype) -> str:
    size = port.layout.size
    layout = port.layout
    return f"{port.name}: {dtype.name} array of shape (..., {size}), {layout.name} {layout.fields}"


class CBatchKernel:
    """One C batch function, called with numpy arrays; see the module doc."""

    def __init__(self, lib: ctypes.CDLL, op: Operation, dtype: type, prefix: str) -> None:
        self.op = op
        self.dtype = np.dtype(dtype)
        suffix = "_f32" if self.dtype == np.float32 else ""
        self.__name__ = op.name + suffix
        self.raw = getattr(lib, f"{prefix}{op.name}_batch{suffix}")
        nports = len(op.inputs) + len(op.outputs)
        self.raw.argtypes = [_c_ssize] + [_c_ptr, _c_ssize] * nports
        self.raw.restype = None
        self.layout = "; ".join(_describe(p, self.dtype) for p in (*op.inputs, *op.outputs))
        address = ctypes.cast(self.raw, ctypes.c_void_p).value or 0
        self._meta = ccall.meta(address, [p.layout.size for p in (*op.inputs, *op.outputs)])
        self._nin, self._nout = len(op.inputs), len(op.outputs)
        self._out_sizes = [p.layout.size for p in op.outputs]
        self._front = ccall.front(self._nin, self._nout, self.dtype.name)
        self._lib, self._soa_symbol = lib, f"{prefix}{op.name}_soa{suffix}"
        self._soa: Any = None  # the _soa function, looked up at its first call

    def __repr__(self) -> str:
        return f"<C batch kernel {self.__name__}: {self.layout}>"

    def __call__(self, *inputs: np.ndarray, out: Any = None) -> Any:
        # The common case in one compiled call (the front checks dtypes, shapes,
        # strides and overlap); anything else, or a status other than OK, takes
        # the general path, which copies or explains. Written for speed: at one
        # element this is the whole cost of a call beside the C (numpy allocates
        # faster than compiled code can return a new array).
        if len(inputs) != self._nin:
            return self._general(inputs, out)
        if out is None:
            rows = _rows(inputs)
            if rows != -2:
                dtype = self.dtype
                if self._nout == 1:
                    size = self._out_sizes[0]
                    o = np.empty(size if rows == -1 else (rows, size), dtype)
                    if self._front(self._meta, *inputs, o) == ccall.OK:
                        return o
                else:
                    outs = tuple(
                        np.empty(size if rows == -1 else (rows, size), dtype)
                        for size in self._out_sizes
                    )
                    if self._front(self._meta, *inputs, *outs) == ccall.OK:
                        return outs
        elif _arrays(inputs):
            if type(out) is np.ndarray:
                if self._nout == 1 and self._front(self._meta, *inputs, out) == ccall.OK:
                    return out
            elif (
                type(out) is tuple
                and len(out) == self._nout
                and _arrays(out)
                and self._front(self._meta, *inputs, *out) == ccall.OK
            ):
                return out
        return self._general(inputs, out)

    def soa(self, *inputs: np.ndarray, out: Any = None) -> Any:
        """The kernel on operands stored as structures of arrays: each a C-contiguous
        ``(size, n)`` array of the kernel's dtype (component c of element i at
        ``[c, i]``, e.g. ``np.ascontiguousarray(X.T)``), the same ``n`` for all; the
        outputs likewise, allocated or given with ``out=`` (a tuple for several).
        Through the C ``_soa`` function, whose loop vectorizes across elements; no
        broadcasting, no copies.

        Raises:
            TypeError, ValueError: an operand is not such an array, or outputs overlap
                inputs or each other.
            UserError: the library's C predates the ``_soa`` functions.
        """
        ports = (*self.op.inputs, *self.op.outputs)
        if len(inputs) != self._nin:
            raise TypeError(f"{self.__name__}.soa takes {self._nin} inputs, {len(inputs)} given")
        n = inputs[0].shape[-1] if isinstance(inputs[0], np.ndarray) else 0
        if out is None:
            outs = [np.empty((size, n), self.dtype) for size in self._out_sizes]
        else:
            outs = list(out) if isinstance(out, tuple) else [out]
            if len(outs) != self._nout:
                raise TypeError(f"{self.__name__}.soa: out= takes {self._nout} arrays")
        arrays = [*inputs, *outs]
        for a, port in zip(arrays, ports, strict=True):
            want = f"a C-contiguous {self.dtype.name} array of shape ({port.layout.size}, {n})"
            if not (isinstance(a, np.ndarray) and a.dtype == self.dtype
                    and a.shape == (port.layout.size, n) and a.flags.c_contiguous):  # fmt: skip
                raise ValueError(f"{self.__name__}.soa: {port.name} must be {want}")
        for i, o in enumerate(outs):
            if not o.flags.writeable:
                raise ValueError(f"{self.__name__}.soa: {self.op.outputs[i].name} is read-only")
            if any(x is not o and _overlap(o, x) for x in arrays):
                raise ValueError(f"{self.__name__}.soa: {self.op.outputs[i].name} overlaps "
                                 "another operand")  # fmt: skip
        if self._soa is None:
            try:
                fn = getattr(self._lib, self._soa_symbol)
            except AttributeError:
                raise UserError(
                    f"the C library has no {self._soa_symbol}: its C was generated before "
                    "the _soa forms; rebuild it (`spatialgen build`) or reinstall spatialgen"
                ) from None
            fn.argtypes = [ctypes.c_size_t] + [_c_ptr] * len(ports)
            fn.restype = None
            self._soa = fn
        self._soa(n, *[a.ctypes.data for a in arrays])
        if out is not None:
            return out
        return outs[0] if self._nout == 1 else tuple(outs)

    def _error(self, kind: type[Exception], port: Port, what: str) -> Exception:
        return kind(f"{self.__name__}: {port.name} {what}; expected {_describe(port, self.dtype)}")

    def _checked(self, a: Any, port: Port) -> np.ndarray:
        if not isinstance(a, np.ndarray):
            raise self._error(TypeError, port, f"is a {type(a).__name__}, not a numpy array")
        if a.dtype != self.dtype:
            raise self._error(TypeError, port, f"has dtype {a.dtype}")
        if a.ndim == 0 or a.shape[-1] != port.layout.size:
            raise self._error(ValueError, port, f"has shape {a.shape}")
        return a

    def _general(self, inputs: Sequence[Any], out: Any) -> Any:
        """Any layout: operands of shape (..., size) broadcast over their leading
        axes, copied where the front cannot take them (values strided within an
        element, axes that do not merge), outputs computed into a buffer where
        they overlap an input or do not merge."""
        op = self.op
        if len(inputs) != len(op.inputs):
            raise TypeError(
                f"{self.__name__} takes {len(op.inputs)} inputs "
                f"({', '.join(p.name for p in op.inputs)}), {len(inputs)} given"
            )
        arrays = [self._checked(a, port) for a, port in zip(inputs, op.inputs, strict=True)]
        try:
            batch = np.broadcast_shapes(*(a.shape[:-1] for a in arrays))
        except ValueError:
            shapes = ", ".join(str(a.shape) for a in arrays)
            raise ValueError(
                f"{self.__name__}: inputs of shapes {shapes} do not broadcast together"
            ) from None
        flat = [_flatten(a, batch) for a in arrays]
        outs, targets = self._outputs(out, batch, arrays)
        if self._front(self._meta, *flat, *targets) != ccall.OK:
            raise AssertionError(f"{self.__name__}: the normalized operands were refused")
        for o, t in zip(outs, targets, strict=True):
            if not np.may_share_memory(o, t):  # computed into a buffer
                o[...] = t.reshape(o.shape)
        if out is not None:
            return out
        return outs[0] if len(outs) == 1 else tuple(outs)

    def _outputs(
        self, out: Any, batch: tuple[int, ...], inputs: Sequence[np.ndarray]
    ) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """The outputs, and what the C writes for each: the output itself as
        (n, size) (or (size,) for one element), or a buffer copied into it."""
        ports = self.op.outputs
        if out is None:
            outs = [np.empty(batch + (p.layout.size,), dtype=self.dtype) for p in ports]
            return outs, [_merged(o, batch) for o in outs]
        outs = list(out) if isinstance(out, tuple) else [out]
        if len(outs) != len(ports):
            raise TypeError(f"{self.__name__}: out= takes {len(ports)} arrays, {len(outs)} given")
        targets = []
        for o, port in zip(outs, ports, strict=True):
            self._checked(o, port)
            if not o.flags.writeable:
                raise self._error(ValueError, port, "is read-only")
            want = batch + (port.layout.size,)
            if o.shape != want:
                raise self._error(ValueError, port, f"has shape {o.shape}, the inputs give {want}")
            if any(x is not o and _overlap(o, x) for x in outs):
                raise self._error(ValueError, port, "overlaps another output")
            if _elements_overlap(o):
                raise self._error(ValueError, port, "has overlapping elements")
            target = _merged(o, batch)
            if not np.may_share_memory(o, target) or any(
                np.may_share_memory(target, x) for x in inputs
            ):  # not a view, or it may overlap an input: compute into a buffer
                target = np.empty(target.shape, self.dtype)
            targets.append(target)
        return outs, targets


def _arrays(values: Sequence[Any]) -> bool:
    """Whether every value is an ndarray: the front's dispatch types nothing else."""
    for a in values:  # noqa: SIM110 - a loop: all() of a generator costs 0.3 us here
        if type(a) is not np.ndarray:
            return False
    return True


def _rows(inputs: Sequence[Any]) -> int:
    """The outputs' rows for ndarray inputs of 1 or 2 dimensions: -1 (one element,
    1-D outputs) when all are 1-D; -2 for anything else. The front checks that
    they broadcast."""
    rows = -1
    for a in inputs:
        if type(a) is not np.ndarray:
            return -2
        shape = a.shape
        if len(shape) == 2:
            if rows == -1 or shape[0] != 1:
                rows = shape[0]
        elif len(shape) != 1:
            return -2
    return rows


def _merged(a: np.ndarray, batch: tuple[int, ...]) -> np.ndarray:
    """``a`` (shape batch + (size,)) as (n, size), or (size,) for no batch axes;
    a copy where its axes do not merge or its element is strided."""
    size = a.shape[-1]
    merged = a.reshape(-1, size) if batch else a
    if size > 1 and merged.size and merged.strides[-1] != merged.itemsize:
        merged = np.ascontiguousarray(merged)
    if merged.ndim == 2 and merged.shape[0] > 1 and merged.strides[0] % merged.itemsize:
        merged = np.ascontiguousarray(merged)
    return merged


def _flatten(a: np.ndarray, batch: tuple[int, ...]) -> np.ndarray:
    """An input as the front takes it: one element (size,) when its leading axes
    are all 1, else broadcast to the batch and merged to (n, size)."""
    if math.prod(a.shape[:-1]) == 1 and math.prod(batch) != 1:
        return _merged(a.reshape(a.shape[-1]), ())
    return _merged(np.broadcast_to(a, batch + a.shape[-1:]), batch)


def _overlap(a: np.ndarray, b: np.ndarray) -> bool:
    try:
        return bool(np.shares_memory(a, b, max_work=100_000))  # type: ignore[arg-type]
    except np.exceptions.TooHardError:
        return True


def _elements_overlap(a: np.ndarray) -> bool:
    """Whether two entries of ``a`` may share memory (a stride-0 or as_strided
    view): false when each axis, smallest stride first, steps past all the
    memory the axes before it span."""
    span = a.itemsize
    axes = zip(a.strides, a.shape, strict=True)
    for step, count in sorted((abs(s), n) for s, n in axes if n > 1):
        if step < span:
            return True
        span += (count - 1) * step
    return False


class BatchLibrary:
    """The batch kernels of one loaded library: ``lib.<kernel>`` (float64) and
    ``lib.<kernel>_f32`` (float32); ``source`` names where its C came from, whose
    symbols start with ``prefix``."""

    def __init__(
        self, cdll: ctypes.CDLL, ops: Iterable[Operation], source: str, prefix: str
    ) -> None:
        self.cdll = cdll
        self.source = source
        self.kernels: dict[str, CBatchKernel] = {}
        for op in ops:
            for dtype in (np.float64, np.float32):
                k = CBatchKernel(self.cdll, op, dtype, prefix)
                self.kernels[k.__name__] = k
        # Plain attributes, so that `lib.qv_apply(...)` costs no __getattr__ call
        # (0.4 us, as much as the call itself); a kernel named like one of the
        # attributes above stays reachable as `lib.kernels[name]`.
        for name, k in self.kernels.items():
            self.__dict__.setdefault(name, k)

    def __getattr__(self, name: str) -> CBatchKernel:
        try:
            return self.__dict__["kernels"][name]
        except KeyError:
            raise AttributeError(
                f"no batch kernel {name!r} in the library of {self.__dict__['source']}"
            ) from None

    def __dir__(self) -> list[str]:
        return sorted(set(super().__dir__()) | set(self.kernels))


@functools.cache
def _cached_library(
    source_dir: Path, package: str, flags: tuple[str, ...], openmp: bool
) -> ctypes.CDLL:
    # A loaded library stays mapped once its file is gone: the folder need not outlive dlopen.
    with tempfile.TemporaryDirectory(prefix="spatialgen-cbatch-") as tmp:
        path = compile_library(Path(tmp), source_dir, package, flags, openmp)
        return ctypes.CDLL(str(path))


def load(
    ops: Iterable[Operation] | None = None, source_dir: Path | None = None,
    package: str = PACKAGE, flags: Sequence[str] | None = None, openmp: bool = False,
    prefix: str | None = None,
) -> BatchLibrary:  # fmt: skip
    """Load the batch kernels of ``ops``: the library installed with the package
    (:func:`installed_library`) when nothing else is asked for, with no compiler and
    nothing written; else compiled (once per process and flags) in a temporary
    folder, removed once it is loaded (or the compile fails).

    Args:
        ops: the operations whose kernels to wrap (default: those of ``spatialgen build``).
        source_dir: the folder of the generated C (default: :func:`generated_c_dir`).
        package: the build's package name, the stem of its C files.
        flags: the compiler's flags (default :data:`FLAGS`; given, the C is compiled).
        openmp: compile the batch loops' OpenMP pragmas.
        prefix: what the C symbols start with (the build's ``--c-prefix``; default
            the package's name and ``_``).

    Raises:
        UserError: the C sources are missing, there is no C compiler, or the C does not compile.
    """
    if ops is None:
        ops = default_operations().values()
    symbols = f"{package}_" if prefix is None else prefix
    installed = installed_library()
    if installed is not None and (source_dir, package, flags, openmp) == (
        None,
        PACKAGE,
        None,
        False,
    ):
        return BatchLibrary(_installed(installed), ops, str(installed), symbols)
    folder = generated_c_dir(package) if source_dir is None else Path(source_dir)
    cdll = _cached_library(folder.resolve(), package, tuple(flags or FLAGS), openmp)
    return BatchLibrary(cdll, ops, str(folder), symbols)


@functools.cache
def _installed(path: Path) -> ctypes.CDLL:
    return ctypes.CDLL(str(path))
