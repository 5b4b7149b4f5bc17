"""A second process that compiles a build's Numba forms while verification runs, so
that a cold build uses both of a machine's cores.

    with ahead(folder, package, entries, ops):   # in the verifying process
        ...                                      # verify: what the warmer compiled
                                                 # is loaded from Numba's cache

Numba compiles in the calling thread and holds the GIL, and compiling each verified
form of each kernel is most of a cold build. The warmer imports the written package
(under the alias verification uses, so that Numba's on-disk cache entries are the
same) and calls each Numba form once on inputs of ones, in the reverse of
verification's order: the two meet in the middle, and verification loads from the
cache what the warmer compiled first. It checks nothing and writes nothing but
Numba's cache in the scratch folder, so a warmer that fails, is slow or is stopped
changes no result: verification compiles whatever is not cached, as before.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import signal
import subprocess
import sys
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from types import FrameType, SimpleNamespace
from typing import TYPE_CHECKING

import numpy as np

from spatialgen.aside import cores as _cores
from spatialgen.emit.base import FLOAT32, Emitted

if TYPE_CHECKING:
    from spatialgen.spec import Operation

# Numba forms a build must have before a second process pays for its start (~2 s).
MIN_FORMS = 4


@contextlib.contextmanager
def ahead(folder: Path, package: str, entries: Sequence[Emitted],
          ops: Mapping[str, Operation]) -> Iterator[None]:  # fmt: skip
    """Compile the Numba forms among ``entries`` in a second process while the block
    runs (on a machine of one core, or for a few forms, nothing is started); the
    process is stopped when the block ends."""
    forms = [e for e in entries if e.target == "numba"]
    # frozen: sys.executable is the application, not an interpreter to run us with
    if _cores() < 2 or len(forms) < MIN_FORMS or getattr(sys, "frozen", False):
        yield
        return
    job = {
        "folder": str(folder), "package": package, "parent": os.getpid(),
        "entries": [dataclasses.asdict(e) for e in reversed(forms)],
        "ports": {name: [[(p.name, p.layout.size) for p in op.inputs],
                         [(p.name, p.layout.size) for p in op.outputs]]
                  for name, op in ops.items()},
    }  # fmt: skip
    try:
        proc = subprocess.Popen(
            [sys.executable, "-m", "spatialgen.warmer"], stdin=subprocess.PIPE,
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, text=True,
        )  # fmt: skip
        assert proc.stdin is not None
        proc.stdin.write(json.dumps(job) + "\n")
        proc.stdin.close()
    except OSError:  # no process to be had: verification compiles it all, as before
        yield
        return
    try:
        yield
    finally:
        proc.terminate()  # it exits at once, or after a cache file it is writing (_Stop)
        try:
            proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def _ports(spec: list[list[tuple[str, int]]]) -> SimpleNamespace:
    """What verification's calls read of an operation: its ports' names and sizes."""
    def ports(pairs: list[tuple[str, int]]) -> tuple[SimpleNamespace, ...]:
        return tuple(SimpleNamespace(name=n, layout=SimpleNamespace(size=s)) for n, s in pairs)

    return SimpleNamespace(inputs=ports(spec[0]), outputs=ports(spec[1]))


# The module that writes Numba's cache files: a file it is writing is named
# `<file>.tmp.<id>` until renamed, and it removes one left half-written on an
# Exception, not on the SystemExit of a stop.
_CACHE_WRITER = os.path.join("numba", "core", "caching.py")


class _Stop:
    """SIGTERM's handler: exit at once, unless the signal came while Numba's cache
    code was running; then ``asked`` is set, and the warmer exits at the next form."""

    asked = False

    def __call__(self, signum: int, frame: FrameType | None) -> None:
        while frame is not None:
            if frame.f_code.co_filename.endswith(_CACHE_WRITER):
                self.asked = True
                return
            frame = frame.f_back
        sys.exit(0)


def main() -> None:
    """The warmer: the job (JSON, one line) on standard input."""
    stop = _Stop()
    signal.signal(signal.SIGTERM, stop)
    from spatialgen.verify import _Loaded, _run, package_alias  # after the handler: slow

    job = json.loads(sys.stdin.readline())
    folder, package = Path(job["folder"]), job["package"]
    entries = [Emitted(**e) for e in job["entries"]]
    with package_alias(folder, package) as alias:
        loaded = _Loaded(folder, package, alias, None)
        for e in entries:
            # stopped while writing a cache file, or verification ended without stopping us
            if stop.asked or os.getppid() != job["parent"]:
                return
            op = _ports(job["ports"][e.kernel])
            dtype = np.float32 if e.precision == FLOAT32 else np.float64
            # ones: every sign check passes; whatever the values give is not looked at
            inputs = {p.name: np.ones((2, p.layout.size), dtype) for p in op.inputs}
            with contextlib.suppress(Exception):
                _run(e, op, loaded, entries, inputs)  # type: ignore[arg-type]


if __name__ == "__main__":
    main()
