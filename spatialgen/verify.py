"""Verification of every function a build writes, loaded from the files as written,
against each operation's independent reference.

    verify(folder, entries, ops, package, cases, seed) -> [one line per operation]
    run_kernel(fn, op, inputs)   -> {port: (n, size) array}   one case per call
    relative_error(got, want)    -> max |got - want| / max(1, |want|)

Each :class:`~spatialgen.emit.base.Emitted` names a function, its target, form
and precision. The Python forms are imported from the written package (under a
private alias, so an installed package of the same name is not touched); the C
forms are compiled from the written sources with the strict flags and called
through ctypes. Float32 forms get float32 inputs and are compared with the
reference evaluated in float64 on the same (rounded) inputs. The C library compiles
in a thread while the Numba forms are verified (the C last), and a second process
(:mod:`spatialgen.warmer`) compiles the Numba forms from the other end of the list.
"""

from __future__ import annotations

import ctypes
import hashlib
import importlib
import importlib.util
import os
import shutil
import sys
import tempfile
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from contextlib import ExitStack, contextmanager, suppress
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from spatialgen.emit.base import FLOAT32, FLOAT64, Emitted
from spatialgen.errors import UserError, VerificationError
from spatialgen.references import Property
from spatialgen.samples import sample_inputs
from spatialgen.spec import Operation
from spatialgen.toolchain import compile_shared, find_compiler
from spatialgen.warmer import ahead

TOLERANCE = 1e-12  # float64, relative to max(1, |reference|)
TOLERANCES = {FLOAT64: TOLERANCE, FLOAT32: 2e-5}
# Cases a pure-Python form is called on at most: it is the slowest by far, and
# its statements are those of the Numba form, which gets every case.
PYTHON_CASES = 200
# In a kept folder (keep_c), written once every form in it has been verified: Numba's
# cache then holds them all.
NUMBA_CACHED = ".numba-cached"
C_FLAGS = ("-std=c99", "-O2", "-Wall", "-Wextra", "-Wpedantic", "-Werror", "-shared", "-fPIC")

Kernel = Callable[..., Any]
Reference = Callable[..., Any] | Property


@contextmanager
def package_alias(folder: Path, package: str) -> Iterator[str]:
    """The package ``folder/python/<package>`` importable under a private name (its
    relative imports work); its modules are dropped from ``sys.modules`` after.

    The name is a function of the folder: Numba's on-disk cache records the module a
    kernel was compiled in, and a later process verifying the same (content-keyed)
    scratch folder must find it under the same name."""
    key = hashlib.sha256(str(folder.resolve()).encode()).hexdigest()[:16]
    alias = f"_spatialgen_verify_{key}_{package}"
    root = folder / "python" / package
    spec = importlib.util.spec_from_file_location(
        alias, root / "__init__.py", submodule_search_locations=[str(root)]
    )
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[alias] = module
    try:
        spec.loader.exec_module(module)
        yield alias
    finally:
        for name in [m for m in sys.modules if m == alias or m.startswith(alias + ".")]:
            del sys.modules[name]


def run_kernel(
    fn: Kernel, op: Operation, inputs: Mapping[str, np.ndarray]
) -> dict[str, np.ndarray]:
    """Call a scalar kernel once per case; outputs as (n, size) arrays of the inputs' dtype."""
    first = next(iter(inputs.values()))
    n, dtype = len(first), first.dtype
    outs = {p.name: np.zeros((n, p.layout.size), dtype=dtype) for p in op.outputs}
    ins = [np.ascontiguousarray(inputs[p.name], dtype=dtype) for p in op.inputs]
    for i in range(n):
        fn(*[a[i] for a in ins], *[outs[p.name][i] for p in op.outputs])
    return outs


def relative_error(got: np.ndarray, want: np.ndarray) -> float:
    """max |got - want| / max(1, |want|), NaN anywhere counting as infinite."""
    if got.shape != want.shape:
        raise VerificationError(f"shape {got.shape} where {want.shape} was expected")
    err = np.abs(got.astype(np.float64) - want) / np.maximum(1.0, np.abs(want))
    return float(np.inf) if np.isnan(err).any() else float(err.max(initial=0.0))


def call_reference(
    op: Operation, reference: Callable[..., Any], inputs: Mapping[str, np.ndarray]
) -> dict[str, np.ndarray]:
    """The reference's outputs as float64 (n, size) arrays.

    Raises:
        UserError: the reference raises, or returns the wrong number or shape of outputs.
    """
    args = [np.asarray(inputs[p.name], dtype=np.float64) for p in op.inputs]
    try:
        result = reference(*args)
    except Exception as exc:  # a user's reference: its failure is theirs, in one line
        raise UserError(f"the reference of {op.name!r} raised {type(exc).__name__}: {exc}") from exc
    parts = result if len(op.outputs) > 1 else (result,)
    if not isinstance(parts, tuple) or len(parts) != len(op.outputs):
        raise UserError(
            f"the reference of {op.name!r} must return {len(op.outputs)} array(s), one per output"
        )
    n = len(args[0])
    out = {}
    for p, part in zip(op.outputs, parts, strict=True):
        arr = np.asarray(part, dtype=np.float64)
        if arr.size != n * p.layout.size:
            raise UserError(
                f"the reference of {op.name!r} returns {arr.shape} for output {p.name!r}; "
                f"it must return ({n}, {p.layout.size})"
            )
        out[p.name] = arr.reshape(n, p.layout.size)
    return out


class _Loaded:
    """The written files, loaded once: Python modules by file, the C library (compiled
    in a thread from :meth:`start_c` on, while Numba compiles in this one)."""

    def __init__(self, folder: Path, package: str, alias: str, keep_c: Path | None) -> None:
        self.folder, self.package, self.alias, self.keep_c = folder, package, alias, keep_c
        self._modules: dict[str, ModuleType] = {}
        self._lib: ctypes.CDLL | None = None
        self._compiling: Future[ctypes.CDLL] | None = None

    def start_c(self, entries: Sequence[Emitted], pool: ThreadPoolExecutor) -> None:
        """Compile the C library in ``pool`` (the compiler runs outside the GIL)."""
        if any(e.target == "c" for e in entries):
            self._compiling = pool.submit(self._load, entries)

    def module(self, path: str) -> ModuleType:
        stem = Path(path).stem
        if stem not in self._modules:
            self._modules[stem] = importlib.import_module(f"{self.alias}.{stem}")
        return self._modules[stem]

    def c_failed(self) -> None:
        """Raise now what compiling the C raised, if it is done and failed (no compiler:
        the build stops before the other forms are verified, not after)."""
        if self._compiling is not None and self._compiling.done():
            self._compiling.result()

    def lib(self, entries: Sequence[Emitted]) -> ctypes.CDLL:
        if self._lib is None:
            self._lib = self._compiling.result() if self._compiling else self._load(entries)
        return self._lib

    def _load(self, entries: Sequence[Emitted]) -> ctypes.CDLL:
        sources = sorted({self.folder / e.path for e in entries if e.target == "c"})
        return load_c(sources, self.package, keep_in=self.keep_c)


def load_c(sources: Sequence[Path], name: str, keep_in: Path | None = None) -> ctypes.CDLL:
    """Compile C ``sources`` with the strict flags into a shared library and load it.

    Args:
        sources: the C files.
        name: the library's name.
        keep_in: a folder to keep the library in, under a name that is a hash of the
            sources, the flags and the compiler, so that a later build of the same
            files loads it instead of compiling again (the batch C takes seconds).

    Raises:
        UserError: no C compiler, or the sources do not compile.
    """
    if keep_in is None:
        # a fresh path every time: dlopen hands back a library already loaded from
        # the same path, however the file changed
        with tempfile.TemporaryDirectory(prefix="spatialgen-c-") as tmp:
            return ctypes.CDLL(str(compile_shared(sources, Path(tmp), name, C_FLAGS)))
    lib = keep_in / f"c-{_library_key(sources)}" / f"lib{name}.so"  # same path, same bits
    if not lib.is_file():
        with tempfile.TemporaryDirectory(prefix="c-", dir=keep_in) as tmp:
            built = compile_shared(sources, Path(tmp), name, C_FLAGS)
            lib.parent.mkdir(exist_ok=True)
            os.replace(built, lib)  # whole or not at all: a killed build leaves no half
    return ctypes.CDLL(str(lib))


def _library_key(sources: Sequence[Path]) -> str:
    """What a compiled library depends on: the sources' text, the flags, the compiler
    (its command, and the file it runs: a compiler upgraded in place is another)."""
    cc = find_compiler()
    binary = shutil.which(cc[0])
    stat = os.stat(binary) if binary else None
    identity = str(stat and (stat.st_mtime_ns, stat.st_size))
    digest = hashlib.sha256("\0".join([*cc, *C_FLAGS, identity]).encode())
    for path in sources:
        digest.update(path.name.encode() + b"\0" + path.read_bytes() + b"\0")
    return digest.hexdigest()[:20]


def c_kernel(lib: ctypes.CDLL, symbol: str, op: Operation, precision: str = FLOAT64) -> Kernel:
    """A Python callable over the scalar C function ``symbol`` of ``op``'s arguments."""
    real = ctypes.c_float if precision == FLOAT32 else ctypes.c_double
    fn = getattr(lib, symbol)
    fn.argtypes = [ctypes.POINTER(real)] * (len(op.inputs) + len(op.outputs))
    fn.restype = None
    return lambda *arrays: fn(*[a.ctypes.data_as(ctypes.POINTER(real)) for a in arrays])


def _c_batch(
    lib: ctypes.CDLL, e: Emitted, op: Operation, ins: list[np.ndarray]
) -> list[np.ndarray]:
    real = ctypes.c_float if e.precision == FLOAT32 else ctypes.c_double
    fn = getattr(lib, e.symbol)
    ports = (*op.inputs, *op.outputs)
    fn.argtypes = [ctypes.c_ssize_t] + [ctypes.POINTER(real), ctypes.c_ssize_t] * len(ports)
    fn.restype = None
    n = len(ins[0])
    outs = [np.zeros((n, p.layout.size), dtype=ins[0].dtype) for p in op.outputs]
    args: list[Any] = [n]
    for a in (*ins, *outs):
        args += [a.ctypes.data_as(ctypes.POINTER(real)), a.shape[1]]
    fn(*args)
    return outs


def _c_scalar(
    lib: ctypes.CDLL, e: Emitted, op: Operation, ins: list[np.ndarray]
) -> list[np.ndarray]:
    """The scalar C function ``e`` called once per case, on the addresses of each
    case's rows (integers: ctypes converts them far faster than array pointers)."""
    fn = getattr(lib, e.symbol)
    fn.argtypes = [ctypes.c_void_p] * (len(op.inputs) + len(op.outputs))
    fn.restype = None
    n = len(ins[0])
    rows = [np.ascontiguousarray(a) for a in ins]
    outs = [np.zeros((n, p.layout.size), dtype=ins[0].dtype) for p in op.outputs]
    starts = [(a.ctypes.data, a.strides[0]) for a in (*rows, *outs)]
    for i in range(n):
        fn(*[base + i * step for base, step in starts])
    return outs


def _c_soa(lib: ctypes.CDLL, e: Emitted, op: Operation, ins: list[np.ndarray]) -> list[np.ndarray]:
    """The C ``_soa`` function ``e`` on ``ins`` ((n, size) arrays), outputs as (n, size)."""
    real = ctypes.c_float if e.precision == FLOAT32 else ctypes.c_double
    fn = getattr(lib, e.symbol)
    fn.argtypes = [ctypes.c_size_t] + [ctypes.POINTER(real)] * (len(op.inputs) + len(op.outputs))
    fn.restype = None
    n = len(ins[0])
    soa = [np.ascontiguousarray(a.T) for a in ins]  # component c of element i at c * n + i
    outs = [np.zeros((p.layout.size, n), dtype=ins[0].dtype) for p in op.outputs]
    fn(n, *[a.ctypes.data_as(ctypes.POINTER(real)) for a in (*soa, *outs)])
    return [o.T for o in outs]


def _run(e: Emitted, op: Operation, loaded: _Loaded, entries: Sequence[Emitted],
         inputs: dict[str, np.ndarray]) -> list[np.ndarray]:  # fmt: skip
    """The outputs of one written function on ``inputs``."""
    ins = [inputs[p.name] for p in op.inputs]
    if e.target == "c":
        lib = loaded.lib(entries)
        if e.form.startswith("batch"):  # batch, batch_fma: n elements with strides
            return _c_batch(lib, e, op, ins)
        if e.form == "soa":  # n elements, each operand component-major
            return _c_soa(lib, e, op, ins)
        return _c_scalar(lib, e, op, ins)
    elif e.form.startswith("gufunc"):
        result = getattr(loaded.module(e.path), e.symbol)(*ins)
        return list(result) if isinstance(result, tuple) else [result]
    elif e.form == "soa":  # structure of arrays: one (size, n) array per operand
        result = getattr(loaded.module(e.path), e.symbol)(*[np.ascontiguousarray(a.T) for a in ins])
        return [r.T for r in (result if isinstance(result, tuple) else (result,))]
    else:
        got = run_kernel(getattr(loaded.module(e.path), e.symbol), op, inputs)
    return [got[p.name] for p in op.outputs]


def _describe(e: Emitted) -> str:
    where = f", scheduled on {e.procs}" if e.procs else ""
    return f"{e.symbol} ({e.target} {e.form}, {e.precision}{where}, in {e.path})"


def verify(
    folder: Path, entries: Sequence[Emitted], ops: Mapping[str, Operation],
    references: Mapping[str, Reference], package: str, cases: int, seed: int,
    keep_c: Path | None = None,
) -> list[str]:  # fmt: skip
    """Call every written function on random valid inputs and compare with the reference.

    Args:
        folder: the written build (the layout ``spatialgen build`` writes).
        entries: every function the build wrote.
        ops: the operations, by name.
        references: the independent reference of each operation that has one.
        package: the Python package and C stem.
        cases: random cases per operation.
        seed: the seed of the random inputs.
        keep_c: where to keep the compiled C for a later build of the same files
            (:func:`load_c`), and where Numba's cache is (the folder itself); None
            compiles it afresh.

    Returns:
        One line per operation: verified on how many cases in which forms, or why not.

    Raises:
        VerificationError: a function disagrees with the reference (kernel, form,
            worst error and the input are named).
        UserError: a user's reference fails.
    """
    by_kernel: dict[str, list[Emitted]] = {}
    for e in entries:
        by_kernel.setdefault(e.kernel, []).append(e)
    # C last: its library compiles in a thread while Numba compiles the other forms
    # here (and in a second process, the warmer, from the other end)
    plan = sorted(entries, key=lambda e: e.target == "c")
    cases_of: dict[tuple[str, str], tuple[dict[str, np.ndarray], Any]] = {}
    with ExitStack() as stack:
        python = any(e.target != "c" for e in entries)  # a C-only build has no package
        alias = stack.enter_context(package_alias(folder, package)) if python else ""
        loaded = _Loaded(folder, package, alias, keep_c)
        loaded.start_c(entries, stack.enter_context(ThreadPoolExecutor(1)))
        cached = keep_c is not None and (keep_c / NUMBA_CACHED).exists()
        if not cached:  # else Numba loads every form from its cache: nothing to share
            stack.enter_context(ahead(folder, package, plan, ops))
        for e in plan:
            loaded.c_failed()
            op, reference = ops[e.kernel], references[e.kernel]
            if (e.kernel, e.precision) not in cases_of:
                cases_of[e.kernel, e.precision] = _cases(op, reference, e.precision, cases, seed)
            inputs, want = cases_of[e.kernel, e.precision]
            use = {k: v[:PYTHON_CASES] for k, v in inputs.items()} if e.target == "python" else (
                inputs)  # fmt: skip
            got = _run(e, op, loaded, entries, use)
            if isinstance(reference, Property):
                _check_property(e, op, reference, got, use)
            else:
                _compare(e, op, got, want, use)
    if keep_c is not None:
        with suppress(OSError):  # only a hint for the next build
            (keep_c / NUMBA_CACHED).touch()
    lines = []
    for name, mine in by_kernel.items():
        forms = sorted({f"{e.target} {e.form}" for e in mine})
        fewer = f" ({min(cases, PYTHON_CASES)} in pure Python)" if cases > PYTHON_CASES else ""
        lines.append(f"  {name}: verified on {cases} random cases{fewer} in {len(mine)} "
                     f"functions: {', '.join(forms)}")  # fmt: skip
    return lines


def _cases(op: Operation, reference: Reference, precision: str, cases: int,
           seed: int) -> tuple[dict[str, np.ndarray], Any]:  # fmt: skip
    """The random inputs of ``op`` in ``precision`` and what the reference gives on
    them (None for a property, which judges each output instead)."""
    if isinstance(reference, Property):
        sample = reference.sample(cases, np.random.default_rng(seed))
    else:
        sample = sample_inputs(op, cases, seed=seed)
    dtype = np.float32 if precision == FLOAT32 else np.float64
    inputs = {k: v.astype(dtype) for k, v in sample.items()}
    want = None if isinstance(reference, Property) else call_reference(op, reference, inputs)
    return inputs, want


def _compare(e: Emitted, op: Operation, got: list[np.ndarray], want: Mapping[str, np.ndarray],
             inputs: Mapping[str, np.ndarray]) -> None:  # fmt: skip
    tol = TOLERANCES[e.precision]
    for port, value in zip(op.outputs, got, strict=True):
        expected = want[port.name][: len(value)]
        err = relative_error(np.asarray(value).reshape(expected.shape), expected)
        if err <= tol:
            continue
        rows = np.abs(np.asarray(value, dtype=np.float64) - expected) / np.maximum(
            1.0, np.abs(expected))  # fmt: skip
        worst = int(np.nanargmax(np.where(np.isnan(rows), np.inf, rows).max(axis=1)))
        shown = ", ".join(f"{p.name}={np.asarray(inputs[p.name][worst]).tolist()}"
                          for p in op.inputs)  # fmt: skip
        raise VerificationError(
            f"{_describe(e)} output {port.name}: relative error {err:.3g} > {tol:g} against "
            f"the reference, worst at {shown}"
        )


def _check_property(e: Emitted, op: Operation, prop: Property, got: list[np.ndarray],
                    inputs: Mapping[str, np.ndarray]) -> None:  # fmt: skip
    outputs = {p.name: np.asarray(v) for p, v in zip(op.outputs, got, strict=True)}
    err = prop.error(dict(inputs), outputs)
    err = np.where(np.isnan(err), np.inf, err)
    tol = prop.tolerance[e.precision]
    if err.max(initial=0.0) <= tol:
        return
    worst = int(np.argmax(err))
    shown = ", ".join(f"{p.name}={np.asarray(inputs[p.name][worst]).tolist()}" for p in op.inputs)
    raise VerificationError(
        f"{_describe(e)}: error {err[worst]:.3g} > {tol:g} against the reference, at {shown}"
    )
