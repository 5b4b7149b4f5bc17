"""The benchmark's C library: the generated kernels and ``harness.c`` compiled
together, and the timers over it (a batch kernel called from C, the copy floor)."""

from __future__ import annotations

import ctypes
import importlib.resources
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from spatialgen import cbatch


class Harness:
    """The C library (generated kernels + the harness) and the timers over it."""

    def __init__(self, flags: Sequence[str] = cbatch.FLAGS) -> None:
        harness_c = importlib.resources.files("spatialgen.bench") / "harness.c"
        # A loaded library stays mapped once its file is gone: the folder need not outlive dlopen.
        with (
            importlib.resources.as_file(harness_c) as source,
            tempfile.TemporaryDirectory(prefix="spatialgen-bench-") as tmp,
        ):
            path = cbatch.compile_library(Path(tmp), flags=flags, extra_sources=[source])
            self.lib = ctypes.CDLL(str(path))
        self.lib.sg_time_batch.restype = ctypes.c_double
        self.lib.sg_time_batch.argtypes = [
            ctypes.c_void_p, ctypes.c_int, ctypes.c_int, ctypes.c_ssize_t,
            ctypes.POINTER(ctypes.c_void_p), ctypes.POINTER(ctypes.c_ssize_t), ctypes.c_long,
        ]  # fmt: skip
        self.lib.sg_time_floor.restype = ctypes.c_double
        self.lib.sg_time_floor.argtypes = [
            ctypes.c_void_p, ctypes.c_size_t, ctypes.c_void_p, ctypes.c_size_t, ctypes.c_long,
            ctypes.c_int,
        ]  # fmt: skip

    def batch_timer(
        self, symbol: str, arrays: Sequence[np.ndarray], nin: int
    ) -> Callable[[int], float]:
        """A timer of ``calls`` calls from C of ``symbol`` on ``arrays`` (inputs, then outputs)."""
        fn = ctypes.cast(getattr(self.lib, symbol), ctypes.c_void_p)
        n = len(arrays[-1])
        ptrs = (ctypes.c_void_p * len(arrays))(*[a.ctypes.data for a in arrays])
        strides = (ctypes.c_ssize_t * len(arrays))(*[a.shape[1] for a in arrays])
        nout = len(arrays) - nin

        def timer(calls: int) -> float:
            t = self.lib.sg_time_batch(fn, nin, nout, n, ptrs, strides, calls)
            if t < 0:
                raise ValueError(f"{symbol}: {nin} inputs, {nout} outputs not timed")
            return t

        return timer

    def floor_timer(self, nread: int, nwrite: int, stores: bool = False) -> Callable[[int], float]:
        """The copy floor: memcpy, or with ``stores`` a loop of ordinary stores."""
        src = np.ones(max(nread, 8) // 8)
        dst = np.empty(max(nwrite, 8) // 8)
        floor = self.lib.sg_time_floor

        def timer(calls: int) -> float:
            return floor(src.ctypes.data, nread, dst.ctypes.data, nwrite, calls, int(stores))

        return timer
