"""The one place that finds and runs the C compiler.

    find_compiler()                                   -> [cc, extra words of $CC]
    compile_shared(sources, out_dir, name, flags, include_dirs) -> out_dir/lib<name>.so

The compiler is ``$CC`` when it is set (it may carry words, ``ccache gcc``),
else ``cc`` or ``gcc`` on the PATH. A missing compiler or a failed compile
raises :class:`~spatialgen.errors.UserError` with one line: what is missing, or
the compiler's first error lines.
"""

from __future__ import annotations

import os
import shlex
import shutil
import subprocess
from collections.abc import Sequence
from pathlib import Path

from spatialgen.errors import UserError

# How many of the compiler's error lines a failed compile reports.
ERROR_LINES = 3


def find_compiler() -> list[str]:
    """The command that runs the C compiler: ``$CC`` if set, else ``cc`` or ``gcc``.

    Raises:
        UserError: ``$CC`` names no executable, or neither ``cc`` nor ``gcc`` is on the PATH.
    """
    env = os.environ.get("CC", "").strip()
    if env:
        words = shlex.split(env)
        found = shutil.which(words[0])
        if found is None:
            raise UserError(f"$CC is {env!r}, which is not an executable; set CC to a C compiler")
        return [found, *words[1:]]
    found = shutil.which("cc") or shutil.which("gcc")
    if found is None:
        raise UserError("no C compiler: install cc or gcc on the PATH, or set $CC to one")
    return [found]


def _first_errors(stderr: str) -> str:
    lines = [line.strip() for line in stderr.splitlines() if line.strip()]
    errors = [line for line in lines if "error" in line.lower()] or lines
    return "; ".join(errors[:ERROR_LINES]) or "no message"


def compile_shared(
    sources: Sequence[Path], out_dir: Path, name: str, flags: Sequence[str],
    include_dirs: Sequence[Path] = (),
) -> Path:  # fmt: skip
    """Compile C ``sources`` (linked with libm) into the shared library ``out_dir/lib<name>.so``.

    Args:
        sources: the C files to compile and link together.
        out_dir: the folder the library is written to (made if absent).
        name: the library's name, without ``lib`` and ``.so``.
        flags: the compiler's flags; they must make a shared library (``-shared -fPIC``).
        include_dirs: folders passed with ``-I``.

    Returns:
        The path of the library.

    Raises:
        UserError: no C compiler, or the sources do not compile (the first error lines).
    """
    cc = find_compiler()
    out_dir.mkdir(parents=True, exist_ok=True)
    lib = out_dir / f"lib{name}.so"
    includes = [arg for d in include_dirs for arg in ("-I", str(d))]
    cmd = [*cc, *flags, *includes, "-o", str(lib), *map(str, sources), "-lm"]
    try:
        done = subprocess.run(cmd, capture_output=True, text=True, check=False)
    except OSError as exc:  # found but not runnable (permissions, a bad binary)
        raise UserError(f"cannot run the C compiler {cc[0]}: {exc.strerror}") from exc
    if done.returncode != 0:
        names = ", ".join(Path(s).name for s in sources)
        raise UserError(
            f"{Path(cc[0]).name} failed to compile {names}: {_first_errors(done.stderr)}"
        )
    return lib
