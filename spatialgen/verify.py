"""Numerical verification of generated kernels against independent references.

    load_targets(files, package, targets) -> {target: {kernel: callable}}
    run_kernel(fn, op, inputs)      -> {port: (n, size) array}
    compare(got, want)              -> worst relative error

A kernel is called one case at a time with float64 arrays (Python and Numba)
or through ctypes on a shared library compiled from the generated C with the
system C compiler. Errors are relative: ``|got - want| / max(1, |want|)``.
"""

from __future__ import annotations

import ctypes
import importlib.util
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from spatialgen.errors import VerificationError
from spatialgen.samples import sample_inputs
from spatialgen.spec import Operation, SpecError

TOLERANCE = 1e-12
C_FLAGS = ("-std=c99", "-O2", "-Wall", "-Wextra", "-Wpedantic", "-Werror", "-shared", "-fPIC")

Kernel = Callable[..., Any]


def import_file(path: Path, name: str) -> ModuleType:
    """Import the module at ``path`` under ``name`` (generated code in a temporary folder)."""
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def compile_c(source_dir: Path, package: str, workdir: Path) -> ctypes.CDLL:
    """Compile ``<package>.c`` with the strict flags into a shared library."""
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        raise VerificationError("no C compiler (cc or gcc) on PATH to verify the C target")
    lib = workdir / f"lib{package}.so"
    cmd = [cc, *C_FLAGS, "-o", str(lib), str(source_dir / f"{package}.c"), "-lm"]
    done = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        raise VerificationError(f"the generated C does not compile: {done.stderr.strip()}")
    return ctypes.CDLL(str(lib))


def c_kernel(lib: ctypes.CDLL, op: Operation) -> Kernel:
    """A Python callable over a C kernel, taking float64 arrays."""
    fn = getattr(lib, op.name)
    ptr = ctypes.POINTER(ctypes.c_double)
    fn.argtypes = [ptr] * (len(op.inputs) + len(op.outputs))
    fn.restype = None

    def call(*arrays: np.ndarray) -> None:
        fn(*[a.ctypes.data_as(ptr) for a in arrays])

    return call


def load_targets(
    files: Mapping[str, str], package: str, targets: Iterable[str], ops: Sequence[Operation],
    workdir: Path,
) -> dict[str, dict[str, Kernel]]:  # fmt: skip
    """Write ``files`` under ``workdir`` and load each target's kernels."""
    for rel, text in files.items():
        path = workdir / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    loaded: dict[str, dict[str, Kernel]] = {}
    for target in targets:
        if target == "c":
            lib = compile_c(workdir / "c", package, workdir)
            loaded[target] = {op.name: c_kernel(lib, op) for op in ops}
        else:
            path = workdir / "python" / package / f"{target}.py"
            module = import_file(path, f"_spatialgen_verify_{package}_{target}")
            loaded[target] = {op.name: getattr(module, op.name) for op in ops}
    return loaded


def run_kernel(
    fn: Kernel, op: Operation, inputs: Mapping[str, np.ndarray]
) -> dict[str, np.ndarray]:
    """Call a scalar kernel once per case; outputs as (n, size) arrays."""
    n = len(next(iter(inputs.values())))
    outs = {p.name: np.zeros((n, p.layout.size)) for p in op.outputs}
    ins = [np.ascontiguousarray(inputs[p.name], dtype=np.float64) for p in op.inputs]
    for i in range(n):
        fn(*[a[i] for a in ins], *[outs[p.name][i] for p in op.outputs])
    return outs


def relative_error(got: np.ndarray, want: np.ndarray) -> float:
    """max |got - want| / max(1, |want|), NaN anywhere counting as infinite."""
    if got.shape != want.shape:
        raise VerificationError(f"shape {got.shape} where {want.shape} was expected")
    err = np.abs(got - want) / np.maximum(1.0, np.abs(want))
    return float(np.inf) if np.isnan(err).any() else float(err.max(initial=0.0))


def verify_user_operations(
    files: Mapping[str, str], package: str, ops: Sequence[Operation], targets: Sequence[str],
    cases: int,
) -> list[str]:  # fmt: skip
    """Verify a build of user operations in every target against the reference
    functions the spec supplies; one line per operation.

    Raises:
        VerificationError: a kernel disagrees with its reference, or the C fails to build.
    """
    lines = []
    with tempfile.TemporaryDirectory() as tmp:
        loaded = load_targets(files, package, targets, ops, Path(tmp))
        for op in ops:
            if op.reference is None:
                lines.append(f"  {op.name}: no reference given, not verified")
                continue
            inputs = sample_inputs(op, cases)
            want = _call_reference(op, inputs)
            for target, fns in loaded.items():
                got = run_kernel(fns[op.name], op, inputs)
                for port in op.outputs:
                    err = relative_error(got[port.name], want[port.name])
                    if not err <= TOLERANCE:
                        raise VerificationError(
                            f"{op.name} ({target}) output {port.name}: relative error "
                            f"{err:.3g} > {TOLERANCE:g} against the reference"
                        )
            lines.append(f"  {op.name}: verified on {cases} random cases in {', '.join(targets)}")
    return lines


def _call_reference(op: Operation, inputs: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    assert op.reference is not None
    result = op.reference(*[inputs[p.name] for p in op.inputs])
    parts = result if len(op.outputs) > 1 else (result,)
    if len(parts) != len(op.outputs):
        raise SpecError(f"reference of {op.name!r} returns {len(parts)} outputs")
    return {
        p.name: np.asarray(part, dtype=np.float64).reshape(-1, p.layout.size)
        for p, part in zip(op.outputs, parts, strict=True)
    }
