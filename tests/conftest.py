"""Shared fixtures: the committed generated kernels, loaded once per session, and the
catalogue's IR kernels as the build compiles them (``kernels``; a module of its own
meaning, the Puma tests', defines its own).

The kernels under test are those of the committed ``generated/`` folder, not a
fresh build: the Python targets are the installed package ``spatialkernels``
(``generated/python/spatialkernels``), the C target is ``generated/c`` compiled
with the strict flags of :func:`spatialgen.verify.load_c`.
"""

from __future__ import annotations

import importlib
import tempfile
from collections.abc import Mapping
from pathlib import Path
from types import ModuleType

import pytest

from spatialgen.emit.base import FLOAT32
from spatialgen.ir import Kernel as IRKernel
from spatialgen.pipeline import compile_operation, default_operations
from spatialgen.verify import Kernel, c_kernel, load_c, package_alias

GENERATED = Path(__file__).resolve().parents[1] / "generated"
PACKAGE = "spatialkernels"
TARGETS = ("python", "numba", "c")

KernelTable = dict[str, Kernel]
OPERATIONS = default_operations()


def _module_kernels(target: str) -> KernelTable:
    module = importlib.import_module(f"{PACKAGE}.{target}")
    return {name: getattr(module, name) for name in OPERATIONS}


@pytest.fixture(scope="session")
def python_kernels() -> KernelTable:
    return _module_kernels("python")


@pytest.fixture(scope="session")
def numba_kernels() -> KernelTable:
    # cache=True in the generated module: later sessions skip the compilation
    return _module_kernels("numba")


@pytest.fixture(scope="session")
def c_kernels(tmp_path_factory: pytest.TempPathFactory) -> KernelTable:
    lib = load_c([GENERATED / "c" / f"{PACKAGE}.c"], PACKAGE)
    return {name: c_kernel(lib, f"{PACKAGE}_{name}", op) for name, op in OPERATIONS.items()}


@pytest.fixture(scope="session")
def kernels() -> dict[str, tuple[IRKernel, IRKernel]]:
    """Each catalogue operation's float64 and float32 kernels, as the build compiles them."""
    return {
        name: (compile_operation(op).kernel, compile_operation(op, "paper", FLOAT32).kernel)
        for name, op in OPERATIONS.items()
    }


@pytest.fixture(params=TARGETS)
def target(request: pytest.FixtureRequest) -> str:
    """Each test that takes ``target`` runs once per target."""
    return request.param


@pytest.fixture
def target_kernels(target: str, request: pytest.FixtureRequest) -> KernelTable:
    """The kernels of ``target``; a target's fixture is only set up when a test needs it."""
    return request.getfixturevalue(f"{target}_kernels")


def import_emitted(files: Mapping[str, str], package: str, module: str) -> ModuleType:
    """The module ``python/<package>/<module>.py`` of emitted ``files``, imported from a
    temporary folder as part of its package (its relative imports work)."""
    root = Path(tempfile.mkdtemp(prefix="spatialgen-test-"))
    for rel, text in files.items():
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    with package_alias(root, package) as alias:
        return importlib.import_module(f"{alias}.{module}")
