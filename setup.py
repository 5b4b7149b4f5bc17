"""The one thing pyproject.toml cannot say: the batched C kernels compiled into the
package when it is built (a wheel, ``pip install .``), so that
``spatialgen.cbatch.load()`` needs no compiler at run time and writes nothing.

Plain shared libraries loaded with ctypes (no Python C API: one binary per
platform, not per Python): ``_cbatch`` for any CPU of the platform and, on x86-64,
``_cbatch_avx2`` for CPUs with AVX2 and FMA (1.3-1.7x faster at N = 1,000 on a
Zen 3: ``scripts/bench_wheel.py``), which ``spatialgen.cbatch`` loads where the CPU
runs it. An editable install builds none: a checkout compiles its generated/c at
run time, as it changes with every ``spatialgen build``.
"""

import platform

from setuptools import Extension, setup
from setuptools.command.build_ext import build_ext

C = "generated/c"
SOURCES = [f"{C}/spatialkernels.c", f"{C}/spatialkernels_batch.c"]
# Portable: no -march=native in a wheel; errno and traps off let the loops with a
# sqrt or a select vectorize (they change no value).
PORTABLE = ["-std=c99", "-O3", "-fno-math-errno", "-fno-trapping-math"]
# AVX2 and FMA, for the loops' 256-bit vectors and transposes; contraction stays off
# (-std=c99) and GCC's basic-block vectorizer is off, which else fuses a multiply
# with an add/sub pair (vfmaddsub): the values are the portable library's, bit for bit.
AVX2 = [*PORTABLE, "-mavx2", "-mfma", "-fno-tree-slp-vectorize"]


class BuildLibrary(build_ext):
    """build_ext for a ctypes library: no PyInit_ symbol, none in an editable install."""

    def run(self) -> None:
        if not getattr(self, "editable_mode", False):
            super().run()

    def get_export_symbols(self, ext: Extension) -> list[str]:
        return []  # every symbol of the C is exported; there is no module init


def _library(name: str, sources: list[str], flags: list[str]) -> Extension:
    return Extension(f"spatialkernels.{name}", sources=sources, include_dirs=[C],
                     extra_compile_args=flags, libraries=["m"])  # fmt: skip


libraries = [_library("_cbatch", [*SOURCES, "spatialgen/cpu_probe.c"], PORTABLE)]
if platform.machine().lower() in ("x86_64", "amd64"):
    libraries.append(_library("_cbatch_avx2", SOURCES, AVX2))

setup(ext_modules=libraries, cmdclass={"build_ext": BuildLibrary})
