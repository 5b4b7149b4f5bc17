"""The generated C batch kernels from Python: a shared library built from
``<package>.c`` and ``<package>_batch.c`` (installed with ``spatialkernels``, or
the checkout's generated/c), loaded with ctypes, behind wrappers that check
every array before the call.

    lib = load()                         # the installed library, or compiled once per process
    out = lib.ht_apply(T, v)             # T (n, 9) or (9,), v (n, 3) or (3,) float64
    lib.qv_compose_f32(A, B, out=out32)  # float32 forms: the _f32 suffix

A wrapper takes each operand as a numpy array of shape ``(n, size)`` or
``(size,)`` (one value for all ``n``: stride 0), of exactly the kernel's dtype
(float64, or float32 for ``_f32``), each element's values contiguous (rows may
be strided, e.g. a column slice ``X[:, 2:11]`` of a wider array). Outputs are
allocated, or given with ``out=`` (a tuple for several outputs), of the exact
shape and dtype, not overlapping any input or each other. Anything else raises
TypeError or ValueError naming the layout expected, before C is called.
"""

from __future__ import annotations

import ctypes
import functools
import importlib.machinery
import importlib.resources
import tempfile
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from spatialgen import toolchain
from spatialgen.errors import UserError
from spatialgen.pipeline import default_operations
from spatialgen.spec import Operation, Port

# The checkout's generated/c, where a source tree (or an editable install) has it.
GENERATED_C = Path(__file__).resolve().parents[1] / "generated" / "c"
PACKAGE = "spatialkernels"
# Strict and fast: the flags the benchmark's targets are stated for.
FLAGS = (
    "-std=c99", "-O3", "-march=native", "-Wall", "-Wextra", "-Wpedantic", "-Werror",
    "-shared", "-fPIC",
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
    """The batch library a plain install (a wheel) compiled into ``spatialkernels``;
    None in a checkout or an editable install, which compile their C at run time."""
    try:
        root = importlib.resources.files(PACKAGE)
    except ModuleNotFoundError:
        return None
    for suffix in importlib.machinery.EXTENSION_SUFFIXES:
        path = root / f"_cbatch{suffix}"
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
    return (
        f"{port.name}: {dtype.name} array of shape (n, {size}) or ({size},), "
        f"{port.layout.name} {port.layout.fields}, each element's {size} values contiguous"
    )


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

    def __repr__(self) -> str:
        return f"<C batch kernel {self.__name__}: {self.layout}>"

    def _error(self, kind: type[Exception], port: Port, what: str) -> Exception:
        return kind(f"{self.__name__}: {port.name} {what}; expected {_describe(port, self.dtype)}")

    def _operand(self, a: Any, port: Port, writable: bool = False) -> tuple[int | None, int]:
        """(rows or None for a single element, element stride in values)."""
        if not isinstance(a, np.ndarray):
            raise self._error(TypeError, port, f"is a {type(a).__name__}, not a numpy array")
        if a.dtype != self.dtype:
            raise self._error(TypeError, port, f"has dtype {a.dtype}")
        size = port.layout.size
        if a.ndim not in (1, 2) or a.shape[-1] != size:
            raise self._error(ValueError, port, f"has shape {a.shape}")
        item = self.dtype.itemsize
        if size > 1 and a.size and a.strides[-1] != item:
            raise self._error(ValueError, port, "has its values strided within an element")
        if writable and not a.flags.writeable:
            raise self._error(ValueError, port, "is read-only")
        if a.ndim == 1:
            return None, 0
        if a.shape[0] == 1:
            return 1, 0
        if a.size and a.strides[0] % item:
            raise self._error(ValueError, port, "has rows not aligned to its dtype")
        return a.shape[0], a.strides[0] // item

    def __call__(self, *inputs: np.ndarray, out: Any = None) -> Any:
        op = self.op
        if len(inputs) != len(op.inputs):
            raise TypeError(
                f"{self.__name__} takes {len(op.inputs)} inputs "
                f"({', '.join(p.name for p in op.inputs)}), {len(inputs)} given"
            )
        args: list[int] = []
        rows: list[int] = []
        for a, port in zip(inputs, op.inputs, strict=True):
            n, stride = self._operand(a, port)
            if n is not None:
                rows.append(n)
            args += [a.ctypes.data, stride]
        big = {n for n in rows if n != 1}
        if len(big) > 1:
            raise ValueError(
                f"{self.__name__}: inputs of {sorted(big)} elements do not broadcast together"
            )
        batch: tuple[int, ...] = (big.pop(),) if big else ((1,) if rows else ())
        n = batch[0] if batch else 1
        outs = self._outputs(out, batch, inputs)
        for o, port in zip(outs, op.outputs, strict=True):
            _, stride = self._operand(o, port, writable=True)
            args += [o.ctypes.data, stride if n > 1 else port.layout.size]
        self.raw(n, *args)
        return outs[0] if len(outs) == 1 else tuple(outs)

    def _outputs(
        self, out: Any, batch: tuple[int, ...], inputs: Sequence[np.ndarray]
    ) -> list[np.ndarray]:
        ports = self.op.outputs
        if out is None:
            return [np.empty(batch + (p.layout.size,), dtype=self.dtype) for p in ports]
        outs = list(out) if isinstance(out, tuple) else [out]
        if len(outs) != len(ports):
            raise TypeError(f"{self.__name__}: out= takes {len(ports)} arrays, {len(outs)} given")
        for o, port in zip(outs, ports, strict=True):
            self._operand(o, port, writable=True)
            want = batch + (port.layout.size,)
            if o.shape != want:
                raise self._error(ValueError, port, f"has shape {o.shape}, the inputs give {want}")
            if o.ndim == 2 and o.shape[0] > 1 and abs(o.strides[0]) < o.strides[1] * o.shape[1]:
                raise self._error(ValueError, port, "has overlapping rows")
            others = [*inputs, *(x for x in outs if x is not o)]
            if any(np.may_share_memory(o, x) and _overlap(o, x) for x in others):
                raise self._error(ValueError, port, "overlaps an input or another output")
        return outs


def _overlap(a: np.ndarray, b: np.ndarray) -> bool:
    try:
        return bool(np.shares_memory(a, b, max_work=100_000))  # type: ignore[arg-type]
    except np.exceptions.TooHardError:
        return True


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
