"""A function run in a second process while the build goes on, for a step whose result
the build needs only at its end (the naive catalogue through the rewrite stage):
the build's first stages use one core, and this uses the other (a warm catalogue
build: 10.6 s -> 8.3 s on two cores, median of 5 paired runs).

    with aside(natural_rows) as rows:   # started now
        ...                             # the build's stages
        section = natural_section(rows())

``rows()`` is the function's value. Where no second process can run (one core, a
frozen application, no process could start) or it ended without a value (the
function raised, or the process died) the function runs in this process when the
value is asked for: the result is the same either way, as the function is
deterministic, and an error is raised here with its own traceback.

The second process is a fresh interpreter that takes this process's ``sys.path``
before it imports anything of ours, checks that it found the same spatialgen, then
reads the function (pickled: a module-level function, sent by name) on its standard
input and writes its pickled value on its standard output. No ``multiprocessing``:
it would leave its resource tracker running after the build, and re-import the
build's main module.
"""

from __future__ import annotations

import contextlib
import os
import pickle
import subprocess
import sys
from collections.abc import Callable, Iterator
from typing import TypeVar

T = TypeVar("T")

# The second process's first lines: this process's sys.path, then our module from it.
_START = ("import pickle, sys; sys.path[:] = pickle.load(sys.stdin.buffer); "
          "from spatialgen.aside import main; main()")  # fmt: skip


def _package() -> str:
    """The file spatialgen was imported from, here."""
    import spatialgen

    return os.path.realpath(spatialgen.__file__)


def cores() -> int:
    """The cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


@contextlib.contextmanager
def aside(fn: Callable[[], T]) -> Iterator[Callable[[], T]]:
    """Start ``fn()`` (a module-level function) in a second process; yield the function
    that returns its value. The process is stopped when the block ends, done or not."""
    # frozen: sys.executable is the application, not an interpreter to run us with
    if cores() < 2 or getattr(sys, "frozen", False):
        yield fn
        return
    try:
        proc = subprocess.Popen([sys.executable, "-c", _START], stdin=subprocess.PIPE,
                                stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)  # fmt: skip
        assert proc.stdin is not None and proc.stdout is not None
        proc.stdin.write(pickle.dumps(sys.path) + pickle.dumps(_package()) + pickle.dumps(fn))
        proc.stdin.close()
    except OSError:  # no process to be had: the value is computed when asked for
        yield fn
        return
    received: list[T] = []

    def value() -> T:
        if not received:
            data = proc.stdout.read()  # type: ignore[union-attr] # all of it, at its exit
            proc.wait()
            try:
                received.append(pickle.loads(data))
            except Exception:  # noqa: BLE001 - ended without a value: computed here
                received.append(fn())
        return received[0]

    try:
        yield value
    finally:
        if proc.poll() is None:
            proc.kill()  # it writes nothing but its standard output: nothing half-done
        proc.wait()
        proc.stdout.close()


def main() -> None:
    """The second process (after :data:`_START` took the path): the package the build
    uses and the function on standard input, its value on standard output (whatever
    the function prints goes to standard error). Another spatialgen than the build's,
    or a function that raises, sends nothing: the build computes the value itself."""
    result = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)
    if pickle.load(sys.stdin.buffer) != _package():
        return
    fn = pickle.load(sys.stdin.buffer)
    pickle.dump(fn(), result)
    result.close()
