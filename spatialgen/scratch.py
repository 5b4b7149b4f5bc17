"""The folder a build's files are verified in before they are written, named by
their content and kept between builds, so that Numba's on-disk cache of the
kernels compiled last time still holds when the same files are verified again.

    scratch_folder(files) -> a locked folder holding exactly ``files``

The folders only speed verification up: what a build writes never depends on
them, and deleting them is always safe. The newest :data:`KEPT` are kept.
"""

from __future__ import annotations

import fcntl
import hashlib
import os
import shutil
import sys
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from importlib.metadata import version
from pathlib import Path

from spatialgen.errors import UserError

KEPT = 8
_COMPLETE = ".complete"  # written last: a folder without it was cut short


def cache_root() -> Path:
    """``$XDG_CACHE_HOME/spatialgen/verify``, or ``~/.cache/spatialgen/verify``."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "spatialgen" / "verify"


# What else Numba's cache depends on: the interpreter, Numba, and how verification loads
# the files (bump LOADING when that changes, or old caches would name modules it no
# longer creates).
LOADING = 2


def _key(files: Mapping[str, str]) -> str:
    digest = hashlib.sha256()
    digest.update(f"{LOADING}\0{sys.version}\0{version('numba')}\0".encode())
    for rel in sorted(files):
        digest.update(rel.encode() + b"\0" + files[rel].encode() + b"\0")
    return digest.hexdigest()[:20]


@contextmanager
def scratch_folder(files: Mapping[str, str]) -> Iterator[Path]:
    """A folder holding exactly ``files``, locked while in use (a concurrent build of
    the same files waits, then uses what the first one wrote)."""
    root = cache_root()
    folder = root / _key(files)
    try:
        root.mkdir(parents=True, exist_ok=True)
        lock = open(folder.with_suffix(".lock"), "w")  # noqa: SIM115 - held across the yield
    except OSError as exc:
        raise UserError(_cannot(root, exc)) from exc
    with lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            if not (folder / _COMPLETE).is_file():
                shutil.rmtree(folder, ignore_errors=True)
                for rel, text in files.items():
                    path = folder / rel
                    path.parent.mkdir(parents=True, exist_ok=True)
                    path.write_text(text, encoding="utf-8", newline="\n")
                (folder / _COMPLETE).write_text("")
            os.utime(folder / _COMPLETE)  # the newest are kept
        except OSError as exc:
            shutil.rmtree(folder, ignore_errors=True)
            raise UserError(_cannot(root, exc)) from exc
        yield folder
    _prune(root)


def _cannot(root: Path, exc: OSError) -> str:
    return (
        f"cannot write the verification folder {root}: {exc.strerror}; free space there, "
        "or set XDG_CACHE_HOME to a writable folder"
    )


def _prune(root: Path) -> None:
    """Remove all but the :data:`KEPT` most recently used folders not in use."""
    folders = [p for p in root.iterdir() if p.is_dir()]
    used = {p: (p / _COMPLETE).stat().st_mtime if (p / _COMPLETE).exists() else 0.0
            for p in folders}  # fmt: skip
    for folder in sorted(folders, key=used.__getitem__, reverse=True)[KEPT:]:
        with open(folder.with_suffix(".lock"), "w") as lock:
            try:
                fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                continue  # in use by another build
            shutil.rmtree(folder, ignore_errors=True)
        folder.with_suffix(".lock").unlink(missing_ok=True)
