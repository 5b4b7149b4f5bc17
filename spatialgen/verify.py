"""Numerical verification of generated kernels against independent references.

    sample_inputs(op, n)            -> {port: (n, size) array}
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
from spatialgen.spec import HT, QV, Mat34, Operation, Quat4, Scalar, SpecError

TOLERANCE = 1e-12
C_FLAGS = ("-std=c99", "-O2", "-Wall", "-Wextra", "-Wpedantic", "-Werror", "-shared", "-fPIC")

Kernel = Callable[..., Any]


def random_unit_quaternions(rng: np.random.Generator, n: int) -> np.ndarray:
    """Unit quaternions, uniform on the sphere, with a quarter of them within
    1e-7 of the identity and a quarter within 1e-7 of a 180-degree rotation."""
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    k = n // 4
    near = rng.normal(size=(2 * k, 4)) * 1e-7
    near[:k, 0] += 1.0  # near 0 degrees
    axes = rng.normal(size=(k, 3))
    near[k:, 1:] += axes / np.linalg.norm(axes, axis=1, keepdims=True)  # near 180 degrees
    near /= np.linalg.norm(near, axis=1, keepdims=True)
    q[: 2 * k] = near
    return q


def rotation_matrices(q: np.ndarray) -> np.ndarray:
    """(n, 3, 3) rotation matrices of unit quaternions, by Rodrigues' formula
    R = I + sin(t) K + (1 - cos(t)) K^2 on the axis-angle of each quaternion."""
    s = q[:, 0]
    v = q[:, 1:]
    sin_half = np.linalg.norm(v, axis=1)
    angle = 2.0 * np.arctan2(sin_half, s)
    axis = np.where(sin_half[:, None] > 0, v / np.where(sin_half > 0, sin_half, 1)[:, None], 0.0)
    K = np.zeros((len(q), 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -axis[:, 2], axis[:, 1], -axis[:, 0]
    K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = axis[:, 2], -axis[:, 1], axis[:, 0]
    eye = np.broadcast_to(np.eye(3), K.shape)
    return eye + np.sin(angle)[:, None, None] * K + (1 - np.cos(angle))[:, None, None] * (K @ K)


def sample_inputs(op: Operation, n: int, seed: int = 0) -> dict[str, np.ndarray]:
    """Random inputs of the right layouts: rigid transforms built from random
    unit quaternions (some near 0 and 180 degrees), vectors from N(0, 1)."""
    rng = np.random.default_rng(seed)
    out: dict[str, np.ndarray] = {}
    for port in op.inputs:
        layout = port.layout
        if layout in (QV, Quat4, HT, Mat34):
            q = random_unit_quaternions(rng, n)
            p = rng.normal(size=(n, 3))
            R = rotation_matrices(q)
            if layout == QV:
                out[port.name] = np.hstack([q, p])
            elif layout == Quat4:
                out[port.name] = q
            elif layout == HT:
                out[port.name] = np.hstack([R[:, :, 1], R[:, :, 2], p])
            else:
                out[port.name] = np.concatenate([R, p[:, :, None]], axis=2).reshape(n, 12)
        elif layout == Scalar:
            out[port.name] = rng.uniform(-np.pi, np.pi, size=(n, 1))
        else:
            out[port.name] = rng.normal(size=(n, layout.size))
    return out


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
