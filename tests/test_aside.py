"""spatialgen.aside: a function run in a second process, its value brought back, and
computed in the build's own process where no second one can help."""

from __future__ import annotations

import os
import time

import pytest

from spatialgen import aside as aside_module
from spatialgen.aside import aside


def _where() -> tuple[int, int]:
    """The process that ran it, and its parent."""
    print("a stray line on standard output")  # must not spoil the value sent back
    return os.getpid(), os.getppid()


def _fails() -> None:
    raise ValueError("the naive catalogue disagrees")


def _dies_in_a_child() -> str:
    if str(os.getppid()) == os.environ.get("ASIDE_TEST_PARENT"):
        os._exit(3)  # ended before it could send anything
    return "computed here"


def _sleeps() -> None:
    time.sleep(60)


def test_the_value_comes_from_a_second_process() -> None:
    if aside_module.cores() < 2:
        pytest.skip("one core: nothing is started")
    with aside(_where) as value:
        pid, parent = value()
        assert value() == (pid, parent)  # asked twice: the same value, no second wait
    assert pid != os.getpid() and parent == os.getpid()


def test_an_error_is_raised_here_with_its_own_traceback() -> None:
    """The second process sends nothing; the function runs here and raises here."""
    with aside(_fails) as value, pytest.raises(ValueError, match="disagrees") as error:
        value()
    assert error.traceback[-1].name == "_fails"


def test_a_process_that_dies_leaves_the_work_to_this_one(monkeypatch: pytest.MonkeyPatch
                                                          ) -> None:  # fmt: skip
    monkeypatch.setenv("ASIDE_TEST_PARENT", str(os.getpid()))
    with aside(_dies_in_a_child) as value:
        assert value() == "computed here"


def test_one_core_runs_it_here(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(aside_module, "cores", lambda: 1)
    with aside(_where) as value:
        assert value() == (os.getpid(), os.getppid())


def test_a_block_that_ends_first_stops_the_process() -> None:
    started = time.perf_counter()
    with pytest.raises(KeyError), aside(_sleeps):
        raise KeyError("the build failed before it asked")
    assert time.perf_counter() - started < 30  # stopped, not waited for


def test_another_spatialgen_in_the_second_process_is_not_used(monkeypatch: pytest.MonkeyPatch
                                                               ) -> None:  # fmt: skip
    """A second process that imports spatialgen from elsewhere than this one (it would
    compute with other code) sends nothing: the value is computed here."""
    monkeypatch.setattr(aside_module, "_package", lambda: "/elsewhere/spatialgen/__init__.py")
    with aside(_where) as value:
        assert value()[0] == os.getpid()
