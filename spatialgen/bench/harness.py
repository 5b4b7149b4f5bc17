"""The benchmark's C library: the generated kernels, ``harness.c`` and, where
Eigen's headers and a C++ compiler are present, ``eigen.cpp``, compiled together;
and the timers over it (a batch kernel called from C, the copy floor).

    Harness(flags, source_dir, eigen, spec_c)
      .batch_timer(symbol, arrays, nin, strides)  .soa_timer(symbol, arrays)  .floor_timer(...)
      .eigen: whether the Eigen contenders were compiled in; .eigen_note: why not
"""

from __future__ import annotations

import ctypes
import importlib.resources
import os
import shlex
import shutil
import subprocess
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from spatialgen import cbatch

# The Eigen contenders' flags: an Eigen user's optimized build, and the headers
# as system headers (their own warnings are not this project's).
EIGEN_FLAGS = ("-std=c++14", "-O3", "-march=native", "-DNDEBUG", "-fno-exceptions", "-fPIC",
               "-Wall", "-Wextra", "-Werror")  # fmt: skip
# The most operands (inputs and outputs) a kernel timed from harness.c may have.
MAX_OPERANDS = 8
EIGEN_DIRS = (Path("/usr/include/eigen3"), Path("/usr/local/include/eigen3"))


def eigen_include() -> Path | None:
    """The folder holding ``Eigen/Geometry``: ``$EIGEN3_INCLUDE_DIR``, or where
    Debian's libeigen3-dev (or a local install) puts it; None if there is none."""
    given = os.environ.get("EIGEN3_INCLUDE_DIR")
    for folder in ([Path(given)] if given else []) + list(EIGEN_DIRS):
        if (folder / "Eigen" / "Geometry").is_file():
            return folder
    return None


def find_cxx() -> list[str] | None:
    """The C++ compiler: ``$CXX`` (it may carry words), else ``g++`` or ``c++``."""
    env = os.environ.get("CXX", "").strip()
    if env:
        words = shlex.split(env)
        found = shutil.which(words[0])
        return [found, *words[1:]] if found else None
    found = shutil.which("g++") or shutil.which("c++")
    return [found] if found else None


def compile_eigen(out_dir: Path) -> tuple[Path | None, str]:
    """``eigen.cpp`` compiled to an object in ``out_dir``, or None and why not."""
    include = eigen_include()
    if include is None:
        return None, ("Eigen skipped: its headers were not found (install libeigen3-dev, or "
                      "set EIGEN3_INCLUDE_DIR)")  # fmt: skip
    cxx = find_cxx()
    if cxx is None:
        return None, "Eigen skipped: no C++ compiler (g++ or c++ on the PATH, or $CXX)"
    source = importlib.resources.files("spatialgen.bench") / "eigen.cpp"
    if not source.is_file():
        return None, "Eigen skipped: eigen.cpp is not installed with spatialgen.bench"
    obj = out_dir / "eigen.o"
    with importlib.resources.as_file(source) as path:
        cmd = [*cxx, *EIGEN_FLAGS, "-isystem", str(include), "-c", str(path), "-o", str(obj)]
        done = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        first = (done.stderr.strip().splitlines() or ["no message"])[0]
        return None, f"Eigen skipped: eigen.cpp did not compile: {first}"
    return obj, f"Eigen {eigen_version(include)} ({Path(cxx[0]).name} {' '.join(EIGEN_FLAGS[:3])})"


def eigen_version(include: Path) -> str:
    """``3.4.0``, read off Eigen's Macros.h (``?`` if it cannot be)."""
    try:
        text = (include / "Eigen" / "src" / "Core" / "util" / "Macros.h").read_text()
    except OSError:
        return "?"
    parts = []
    for word in ("WORLD", "MAJOR", "MINOR"):
        for line in text.splitlines():
            if line.startswith(f"#define EIGEN_{word}_VERSION "):
                parts.append(line.split()[-1])
                break
    return ".".join(parts) if len(parts) == 3 else "?"


class Harness:
    """The C library (generated kernels + the harness + Eigen) and the timers over it.

    Args:
        flags: the C compiler's flags.
        source_dir: the catalogue's generated C (default:
            :func:`spatialgen.cbatch.generated_c_dir`), which the harness's loops call.
        eigen: compile the Eigen contenders in, where Eigen and a C++ compiler are present.
        spec_c: the C folder and package of a spec's build, linked in beside (its
            symbols must not be the catalogue's: another package than ``spatialkernels``).
    """

    def __init__(
        self, flags: Sequence[str] = cbatch.FLAGS, source_dir: Path | None = None,
        eigen: bool = True, spec_c: tuple[Path, str] | None = None,
    ) -> None:  # fmt: skip
        harness_c = importlib.resources.files("spatialgen.bench") / "harness.c"
        # A loaded library stays mapped once its file is gone: the folder need not outlive dlopen.
        with (
            importlib.resources.as_file(harness_c) as source,
            tempfile.TemporaryDirectory(prefix="spatialgen-bench-") as tmp,
        ):
            obj, self.eigen_note = (compile_eigen(Path(tmp)) if eigen else
                                    (None, "Eigen not compiled in"))  # fmt: skip
            extra = [source, *([obj] if obj else [])]
            if spec_c is not None:  # its files include their own headers, found beside them
                folder, package = spec_c
                extra += [folder / f"{package}.c", folder / f"{package}_batch.c"]
            path = cbatch.compile_library(Path(tmp), source_dir, flags=flags, extra_sources=extra)
            self.lib = ctypes.CDLL(str(path))
        self.eigen = obj is not None
        self.lib.sg_time_batch.restype = ctypes.c_double
        self.lib.sg_time_batch.argtypes = [
            ctypes.c_void_p, ctypes.c_int, ctypes.c_int, ctypes.c_ssize_t,
            ctypes.POINTER(ctypes.c_void_p), ctypes.POINTER(ctypes.c_ssize_t), ctypes.c_long,
        ]  # fmt: skip
        self.lib.sg_time_soa.restype = ctypes.c_double
        self.lib.sg_time_soa.argtypes = [
            ctypes.c_void_p, ctypes.c_int, ctypes.c_size_t, ctypes.POINTER(ctypes.c_void_p),
            ctypes.c_long,
        ]  # fmt: skip
        self.lib.sg_time_floor.restype = ctypes.c_double
        self.lib.sg_time_floor.argtypes = [
            ctypes.c_void_p, ctypes.c_size_t, ctypes.c_void_p, ctypes.c_size_t, ctypes.c_long,
            ctypes.c_int,
        ]  # fmt: skip

    def call(self, symbol: str, n: int, arrays: Sequence[np.ndarray], nin: int,
             strides: Sequence[int] | None = None) -> None:  # fmt: skip
        """One call of ``symbol`` on ``n`` elements (the timer's, once)."""
        self.batch_timer(symbol, arrays, nin, strides, n)(1)

    def batch_timer(
        self, symbol: str, arrays: Sequence[np.ndarray], nin: int,
        strides: Sequence[int] | None = None, n: int | None = None,
        library: ctypes.CDLL | None = None,
    ) -> Callable[[int], float]:  # fmt: skip
        """A timer of ``calls`` calls from C of ``symbol`` on ``arrays`` (inputs, then
        outputs), each operand's stride its row length unless ``strides`` are given
        (0 broadcasts an input), on ``n`` elements (default: the last array's rows);
        ``symbol`` is the harness's unless another loaded ``library`` is given."""
        fn = ctypes.cast(getattr(library or self.lib, symbol), ctypes.c_void_p)
        count = len(arrays[-1]) if n is None else n
        ptrs = (ctypes.c_void_p * len(arrays))(*[a.ctypes.data for a in arrays])
        given = [a.shape[-1] for a in arrays] if strides is None else list(strides)
        steps = (ctypes.c_ssize_t * len(arrays))(*given)
        nout = len(arrays) - nin

        # The C has the arrays' addresses: the default argument keeps them alive as
        # long as the timer (a caller's arrays may be gone before it samples).
        def timer(calls: int, _held: tuple[np.ndarray, ...] = tuple(arrays)) -> float:
            t = self.lib.sg_time_batch(fn, nin, nout, count, ptrs, steps, calls)
            if t < 0:
                raise ValueError(f"{symbol}: {nin} inputs, {nout} outputs not timed")
            return t

        return timer

    def soa_timer(self, symbol: str, arrays: Sequence[np.ndarray]) -> Callable[[int], float]:
        """A timer of ``calls`` calls from C of the structure-of-arrays function
        ``symbol`` on ``arrays`` (inputs, then outputs; each C-contiguous ``(size, n)``)."""
        fn = ctypes.cast(getattr(self.lib, symbol), ctypes.c_void_p)
        count = arrays[-1].shape[1]
        ptrs = (ctypes.c_void_p * len(arrays))(*[a.ctypes.data for a in arrays])

        def timer(calls: int, _held: tuple[np.ndarray, ...] = tuple(arrays)) -> float:
            t = self.lib.sg_time_soa(fn, len(arrays), count, ptrs, calls)
            if t < 0:
                raise ValueError(f"{symbol}: {len(arrays)} operands not timed")
            return t

        return timer

    def floor_timer(self, nread: int, nwrite: int, stores: bool = False,
                    streaming: bool = False) -> Callable[[int], float]:  # fmt: skip
        """The copy floor: memcpy, or with ``stores`` a loop of ordinary stores, or with
        ``streaming`` one of AVX streaming stores (ValueError without AVX)."""
        src = np.ones(max(nread, 8) // 8)
        dst = np.empty(max(nwrite, 8) // 8)
        floor = self.lib.sg_time_floor
        mode = 2 if streaming else int(stores)

        def timer(calls: int) -> float:
            t = floor(src.ctypes.data, nread, dst.ctypes.data, nwrite, calls, mode)
            if t < 0:
                raise ValueError("the streaming floor needs AVX (the harness compiled without)")
            return t

        return timer
