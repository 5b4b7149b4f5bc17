"""The kernels' Numba decorator where Numba has nowhere to write its cache (a
read-only install and no writable user cache folder): Numba raises at decoration,
which made ``import spatialkernels.numba`` fail; the kernels now compile uncached,
with one warning per file that names NUMBA_CACHE_DIR.

A function defined by ``exec`` has no file, so Numba finds no cache folder for it
either: the same error from the same place, whatever the permissions (the tests
run as root in CI, where a read-only folder is still writable)."""

from __future__ import annotations

import warnings

import numba
import pytest

from spatialgen.runtime import jit as runtime


def _fileless(name: str) -> object:
    namespace: dict[str, object] = {}
    exec(compile(f"def {name}(x):\n    return 2.0 * x + 1.0\n", "<no file>", "exec"), namespace)
    return namespace[name]


def test_numba_refuses_to_cache_a_fileless_function() -> None:
    """The premise: cache=True raises for such a function (if a later Numba stops
    raising, ``cached`` is simply never needed)."""
    with pytest.raises(RuntimeError, match="no locator available"):
        numba.njit(cache=True)(_fileless("plain"))


def test_uncached_kernels_compile_and_warn_once_per_file() -> None:
    runtime._UNCACHED.discard("<no file>")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        first = runtime.jit(_fileless("first"))
        second = runtime.jit(_fileless("second"))
    assert first(1.5) == 4.0 and second(0.0) == 1.0
    messages = [str(w.message) for w in caught if w.category is runtime.NumbaCacheWarning]
    assert len(messages) == 1 and "NUMBA_CACHE_DIR" in messages[0], messages


def test_other_errors_of_the_decorator_are_not_hidden() -> None:
    def decorator(cache: bool, **options: object) -> object:
        raise RuntimeError("something else")

    with pytest.raises(RuntimeError, match="something else"):
        runtime.cached(decorator, _fileless("other"))
