"""A function run in a second process while the build goes on, for a step whose result
the build needs only at its end (the naive catalogue through the rewrite stage):
the build's first stages use one core, and this uses the other (a warm catalogue
build: 11.6 s -> 7.5 s on two cores).

    with aside(natural_rows) as rows:   # started now
        ...                             # the build's stages
        section = natural_section(rows())

``rows()`` is the function's value, or its exception raised again. Where no second
process can run (one core, a frozen application, a daemonic process, no process
could start, or it died) the function runs in this process when the value is asked
for: the result is the same either way, as the function is deterministic.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import sys
from collections.abc import Callable, Iterator
from multiprocessing.connection import Connection
from typing import TypeVar

T = TypeVar("T")


def cores() -> int:
    """The cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def _run(fn: Callable[[], object], pipe: Connection) -> None:
    """The second process: ``fn``'s value, or the exception it raised, sent back."""
    try:
        pipe.send((True, fn()))
    except BaseException as e:  # noqa: BLE001 - raised again in the build's process
        pipe.send((False, e))


@contextlib.contextmanager
def aside(fn: Callable[[], T]) -> Iterator[Callable[[], T]]:
    """Start ``fn()`` (a module-level function, sent to the process by name) in a
    second process; yield the function that returns its value. The process is
    stopped when the block ends, done or not."""
    # a daemonic process (a pool's worker) may not start one of its own
    if cores() < 2 or getattr(sys, "frozen", False) or multiprocessing.current_process().daemon:
        yield fn
        return
    # spawn, not fork: the build's process may hold threads (a progress line, Numba's)
    context = multiprocessing.get_context("spawn")
    try:
        reader, writer = context.Pipe(duplex=False)
        process = context.Process(target=_run, args=(fn, writer), daemon=True)
        process.start()
        writer.close()
    except OSError:  # no process could start here: the value is computed when asked
        yield fn
        return

    received: list[tuple[bool, object]] = []

    def value() -> T:
        if not received:
            try:
                received.append(reader.recv())
            except (EOFError, OSError):  # the process died without a value: compute it here
                received.append((True, fn()))
        ok, got = received[0]
        if not ok:
            raise got  # type: ignore[misc]
        return got  # type: ignore[return-value]

    try:
        yield value
    finally:
        if process.is_alive():
            process.terminate()
        process.join()
        reader.close()
