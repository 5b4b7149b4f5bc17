"""spatialgen.aside: a function run in a second process, its value or its exception
brought back, and computed in the build's own process where no second one can help."""

from __future__ import annotations

import multiprocessing
import os

import pytest

from spatialgen import aside as aside_module
from spatialgen.aside import aside


def _where() -> tuple[int, bool]:
    """The process that ran it, and whether it is a child of another."""
    return os.getpid(), multiprocessing.parent_process() is not None


def _fails() -> None:
    raise ValueError("the naive catalogue disagrees")


def _dies_in_a_child() -> str:
    if multiprocessing.parent_process() is not None:
        os._exit(3)  # killed before it could send anything
    return "computed here"


def test_the_value_comes_from_a_second_process() -> None:
    if aside_module.cores() < 2:
        pytest.skip("one core: nothing is started")
    with aside(_where) as value:
        pid, child = value()
        assert value() == (pid, child)  # asked twice: the same value, no second wait
    assert child and pid != os.getpid()


def test_an_exception_is_raised_again_here() -> None:
    with aside(_fails) as value, pytest.raises(ValueError, match="disagrees"):
        value()


def test_a_process_that_dies_leaves_the_work_to_this_one() -> None:
    with aside(_dies_in_a_child) as value:
        assert value() == "computed here"


def test_one_core_runs_it_here(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(aside_module, "cores", lambda: 1)
    with aside(_where) as value:
        assert value() == (os.getpid(), multiprocessing.parent_process() is not None)


def test_a_block_that_ends_first_stops_the_process() -> None:
    with pytest.raises(KeyError), aside(_where):
        raise KeyError("the build failed before it asked")
    assert multiprocessing.active_children() == []


def test_a_daemonic_process_runs_it_here(monkeypatch: pytest.MonkeyPatch) -> None:
    """A pool's worker (daemonic) may not start a process: no error, the value here."""

    class Daemon:
        daemon = True

    monkeypatch.setattr(aside_module.multiprocessing, "current_process", lambda: Daemon())
    with aside(_where) as value:
        assert value()[0] == os.getpid()
