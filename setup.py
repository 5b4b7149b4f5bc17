"""The one thing pyproject.toml cannot say: the batched C kernels compiled into the
package when it is built (a wheel, ``pip install .``), so that
``spatialgen.cbatch.load()`` needs no compiler at run time and writes nothing.

A plain shared library loaded with ctypes (no Python C API: one binary per
platform, not per Python). An editable install builds none: a checkout compiles
its generated/c at run time, as it changes with every ``spatialgen build``.
"""

from setuptools import Extension, setup
from setuptools.command.build_ext import build_ext

C = "generated/c"


class BuildLibrary(build_ext):
    """build_ext for a ctypes library: no PyInit_ symbol, none in an editable install."""

    def run(self) -> None:
        if not getattr(self, "editable_mode", False):
            super().run()

    def get_export_symbols(self, ext: Extension) -> list[str]:
        return []  # every symbol of the C is exported; there is no module init


setup(
    ext_modules=[
        Extension(
            "spatialkernels._cbatch",
            sources=[f"{C}/spatialkernels.c", f"{C}/spatialkernels_batch.c"],
            include_dirs=[C],
            # portable: no -march=native in a wheel; errno and traps off let the loops
            # with a sqrt or a select vectorize (they change no value)
            extra_compile_args=["-std=c99", "-O3", "-fno-math-errno", "-fno-trapping-math"],
            libraries=["m"],
        )
    ],
    cmdclass={"build_ext": BuildLibrary},
)
