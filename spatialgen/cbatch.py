"""The generated C batch kernels from Python: a shared library built from
``generated/c/<package>.c`` and ``<package>_batch.c``, loaded with ctypes,
behind wrappers that check every array before the call.

    lib = load()                         # compiles once per flags, in a temp folder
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
import shutil
import subprocess
import tempfile
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from spatialgen.pipeline import default_operations
from spatialgen.spec import Operation, Port

GENERATED_C = Path(__file__).resolve().parents[1] / "generated" / "c"
PACKAGE = "spatialkernels"
# Strict and fast: the flags the benchmark's targets are stated for.
FLAGS = (
    "-std=c99", "-O3", "-march=native", "-Wall", "-Wextra", "-Wpedantic", "-Werror",
    "-shared", "-fPIC",
)  # fmt: skip

_c_ssize = ctypes.c_ssize_t
_c_ptr = ctypes.c_void_p


class BuildError(RuntimeError):
    """The C compiler is missing or the generated C does not compile."""


def compile_library(
    out_dir: Path, source_dir: Path = GENERATED_C, package: str = PACKAGE,
    flags: Sequence[str] = FLAGS, openmp: bool = False, extra_sources: Iterable[Path] = (),
) -> Path:  # fmt: skip
    """Compile ``<package>.c``, ``<package>_batch.c`` (and ``extra_sources``) into
    ``out_dir/lib<package>.so``."""
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        raise BuildError("no C compiler (cc or gcc) on PATH")
    if not (source_dir / f"{package}_batch.c").is_file():
        # GENERATED_C is the checkout's generated/c, absent from a plain install
        raise BuildError(
            f"no {package}_batch.c in {source_dir}: pass source_dir, the c/ folder of a "
            "build (`spatialgen build --out DIR` writes DIR/c)"
        )
    out_dir.mkdir(parents=True, exist_ok=True)
    lib = out_dir / f"lib{package}{'_omp' if openmp else ''}.so"
    sources = [str(source_dir / f"{package}.c"), str(source_dir / f"{package}_batch.c"),
               *map(str, extra_sources)]  # fmt: skip
    cmd = [cc, *flags, *(["-fopenmp"] if openmp else []), "-I", str(source_dir), "-o", str(lib),
           *sources, "-lm"]  # fmt: skip
    done = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        raise BuildError(f"{' '.join(cmd)} failed:\n{done.stderr.strip()}")
    return lib


def _describe(port: Port, dtype: np.dtype) -> str:
    size = port.layout.size
    return (
        f"{port.name}: {dtype.name} array of shape (n, {size}) or ({size},), "
        f"{port.layout.name} {port.layout.fields}, each element's {size} values contiguous"
    )


class CBatchKernel:
    """One C batch function, called with numpy arrays; see the module doc."""

    def __init__(self, lib: ctypes.CDLL, op: Operation, dtype: type) -> None:
        self.op = op
        self.dtype = np.dtype(dtype)
        suffix = "_f32" if self.dtype == np.float32 else ""
        self.__name__ = op.name + suffix
        self.raw = getattr(lib, f"{op.name}_batch{suffix}")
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
    """The batch kernels of one compiled library: ``lib.<kernel>`` (float64) and
    ``lib.<kernel>_f32`` (float32)."""

    def __init__(self, path: Path, ops: Iterable[Operation]) -> None:
        self.path = path
        self.cdll = ctypes.CDLL(str(path))
        self.kernels: dict[str, CBatchKernel] = {}
        for op in ops:
            for dtype in (np.float64, np.float32):
                k = CBatchKernel(self.cdll, op, dtype)
                self.kernels[k.__name__] = k

    def __getattr__(self, name: str) -> CBatchKernel:
        try:
            return self.__dict__["kernels"][name]
        except KeyError:
            raise AttributeError(f"no batch kernel {name!r} in {self.__dict__['path']}") from None

    def __dir__(self) -> list[str]:
        return sorted(set(super().__dir__()) | set(self.kernels))


@functools.cache
def _cached_library(source_dir: Path, package: str, flags: tuple[str, ...], openmp: bool) -> Path:
    out = Path(tempfile.mkdtemp(prefix="spatialgen-cbatch-"))
    return compile_library(out, source_dir, package, flags, openmp)


def load(
    ops: Iterable[Operation] | None = None, source_dir: Path = GENERATED_C,
    package: str = PACKAGE, flags: Sequence[str] = FLAGS, openmp: bool = False,
) -> BatchLibrary:  # fmt: skip
    """Compile (once per process and flags) and load the batch kernels of
    ``ops`` (default: those of ``spatialgen build``)."""
    if ops is None:
        ops = default_operations().values()
    path = _cached_library(Path(source_dir).resolve(), package, tuple(flags), openmp)
    return BatchLibrary(path, ops)
