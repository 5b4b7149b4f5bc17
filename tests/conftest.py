"""Shared fixtures: the committed generated kernels, loaded once per session.

The kernels under test are those of the committed ``generated/`` folder, not a
fresh build: the Python targets are the installed package ``spatialkernels``
(``generated/python/spatialkernels``), the C target is ``generated/c`` compiled
with the strict flags of :func:`spatialgen.verify.compile_c`.
"""

from __future__ import annotations

import importlib
from pathlib import Path

import pytest

from spatialgen.pipeline import default_operations
from spatialgen.verify import Kernel, c_kernel, compile_c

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
    lib = compile_c(GENERATED / "c", PACKAGE, tmp_path_factory.mktemp("c"))
    return {name: c_kernel(lib, op) for name, op in OPERATIONS.items()}


@pytest.fixture(params=TARGETS)
def target(request: pytest.FixtureRequest) -> str:
    """Each test that takes ``target`` runs once per target."""
    return request.param


@pytest.fixture
def target_kernels(target: str, request: pytest.FixtureRequest) -> KernelTable:
    """The kernels of ``target``; a target's fixture is only set up when a test needs it."""
    return request.getfixturevalue(f"{target}_kernels")
