"""The output folder of a build: guarded, written whole, swapped in atomically, and
compared with what a build would write.

A build writes into a fresh temporary folder beside ``out`` (``.<name>.new-<token>``),
then swaps it with ``out`` in one step, Linux's ``renameat2(RENAME_EXCHANGE)``, and
removes the old copy. At every instant ``out`` holds the complete old folder or the
complete new one, whether the build fails or is killed. While it writes, a build holds
an ``flock`` on its temporary folder, so that the next build can tell the leftovers of
dead builds (which it removes) from folders that a concurrent build is still writing.

Where the exchange is unavailable (a kernel before 3.15, a C library without
``renameat2``, a file system without the flag, or macOS and the BSDs), the swap is two
renames: ``out`` to ``.<name>.old-<token>``, then the new folder to ``out``. A failing
second rename puts the old folder back; a build killed between the two renames leaves no
``out`` until the next build puts the old folder back; and concurrent builds into one
folder may fail (run one at a time).

Atomic means against failures and kills, not power loss: nothing is fsynced. POSIX only
(``fcntl``).
"""

from __future__ import annotations

import ctypes
import difflib
import errno
import fcntl
import os
import re
import shutil
import tempfile
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path, PurePosixPath

from spatialgen.errors import UserError

MARKER = ".spatialgen"  # names the folder as written by spatialgen build
MARKER_TEXT = "This folder is written by `spatialgen build`; it replaces the folder whole.\n"
IGNORED_PARTS = ("__pycache__",)
IGNORED_SUFFIXES = (".pyc", ".nbi", ".nbc")

_AT_FDCWD = -100
_RENAME_EXCHANGE = 2
# the flag or the call is missing: fall back to two renames
_UNSUPPORTED = {errno.ENOSYS, errno.EINVAL, errno.ENOTSUP, errno.EOPNOTSUPP}

Stage = Callable[[str], None]


class _NoExchange(Exception):
    """This system cannot exchange two paths atomically."""


def _load_renameat2() -> Callable[..., int] | None:
    try:
        fn = ctypes.CDLL(None, use_errno=True).renameat2
    except (OSError, AttributeError, TypeError):
        return None
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    fn.restype = ctypes.c_int
    return fn


_RENAMEAT2 = _load_renameat2()


def _exchange(a: Path, b: Path) -> None:
    """Swap the paths ``a`` and ``b`` in one step; raises ``_NoExchange`` where the
    system cannot."""
    if _RENAMEAT2 is None:
        raise _NoExchange
    if _RENAMEAT2(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return
    code = ctypes.get_errno()
    if code in _UNSUPPORTED:
        raise _NoExchange
    raise OSError(code, os.strerror(code), str(a), None, str(b))


def _leftover_pattern(name: str) -> re.Pattern[str]:
    # ours (new-/old-), and bare 8-character tempfile names of builds before this module
    return re.compile(rf"\.{re.escape(name)}\.(?:(new|old)-[a-z0-9_]+|[a-z0-9_]{{8}})")


def _lock(path: Path, *, wait: bool) -> int | None:
    """An fd of the folder ``path`` holding an exclusive flock, or None when another
    process holds it (and ``wait`` is false) or ``path`` is not a folder any more."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW)
    except OSError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | (0 if wait else fcntl.LOCK_NB))
        # the name may have been removed (or reused) between the open and the lock
        if os.lstat(path).st_ino == os.fstat(fd).st_ino:
            return fd
    except OSError:
        pass
    os.close(fd)
    return None


def remove_leftovers(out: Path) -> list[Path]:
    """Remove the folders that dead builds left beside ``out``: their temporary folders,
    and old copies they did not get to remove. A folder that a live build holds locked
    is kept. When ``out`` is missing (a build killed between the two renames of the
    fallback), the old copy is put back instead of removed.

    Args:
        out: the output folder whose leftovers to remove.

    Returns:
        The leftovers removed or put back.
    """
    out = out.resolve()
    pattern = _leftover_pattern(out.name)
    try:
        names = sorted(os.listdir(out.parent))
    except OSError:
        return []
    done = []
    for name in names:
        match = pattern.fullmatch(name)
        if match is None:
            continue
        path = out.parent / name
        fd = _lock(path, wait=False)  # None for a symlink or a file too
        if fd is None:
            continue
        try:
            if match.group(1) is None and any(path.iterdir()) and not (path / MARKER).is_file():
                continue  # a bare name with someone else's files: not ours to remove
            if match.group(1) == "old" and not os.path.lexists(out):
                os.rename(path, out)
            else:
                shutil.rmtree(path, ignore_errors=True)
        except OSError:
            continue
        finally:
            os.close(fd)
        if not os.path.lexists(path):
            done.append(path)
    return done


def _inside(path: Path, folder: Path) -> bool:
    return path == folder or folder in path.parents


def check_destination(out: Path, *, keep: Sequence[Path] = ()) -> None:
    """Refuse, before anything is written, an ``out`` that a build must not replace.

    Args:
        out: the output folder, which a build replaces whole.
        keep: paths a build must not delete, such as the spec file.

    Raises:
        UserError: ``out`` is or contains the current directory or the home folder, is a
            filesystem root, a mount point, a file, holds files without the marker, holds
            a path of ``keep``, or its parent cannot be created or written.
    """
    given = out
    out = out.resolve()
    advice = "give a folder of its own, such as generated (a build replaces its folder whole)"
    if out.parent == out:
        raise UserError(f"--out {given} is a filesystem root; {advice}")
    if _inside(Path.cwd().resolve(), out):
        raise UserError(f"--out {given} is or contains the current directory; {advice}")
    try:
        home = Path.home().resolve()
    except RuntimeError:  # no HOME and no passwd entry: nothing to protect
        home = None
    if home is not None and _inside(home, out):
        raise UserError(f"--out {given} is or contains your home folder; {advice}")
    for path in keep:
        if _inside(path.resolve(), out):
            raise UserError(
                f"--out {given} contains {path}, which a build would delete; "
                "keep it outside --out or choose another --out"
            )
    if os.path.lexists(out) and not out.is_dir():
        raise UserError(f"--out {given} is a file, not a folder; give a folder")
    if out.is_dir():
        if os.path.ismount(out):
            raise UserError(
                f"--out {given} is a mount point, which cannot be replaced; give a folder inside it"
            )
        try:
            foreign = any(out.iterdir()) and not (out / MARKER).is_file()
        except OSError as exc:
            raise UserError(
                f"cannot read --out {given}: {exc.strerror}; fix it or choose another --out"
            ) from exc
        if foreign:
            raise UserError(
                f"--out {given} holds files that spatialgen did not write (no {MARKER}); "
                "give an empty or new folder (a build replaces its folder whole)"
            )
    ancestor, writable = writable_ancestor(out.parent)
    if not writable:
        raise UserError(
            f"cannot write --out {given}: {ancestor} is not a writable folder; choose another --out"
        )


def writable_ancestor(path: Path) -> tuple[Path, bool]:
    """The nearest existing path at or above ``path``, and whether it is a folder this
    process can make, rename and delete entries in."""
    ancestor = path
    while not os.path.lexists(ancestor):
        ancestor = ancestor.parent
    return ancestor, ancestor.is_dir() and os.access(ancestor, os.W_OK | os.X_OK)


def _complete(files: Mapping[str, str]) -> dict[str, str]:
    """``files`` as written: with the marker."""
    return {MARKER: MARKER_TEXT, **files}


def _new_folder(out: Path) -> tuple[Path, int]:
    """A fresh temporary folder beside ``out``, and an fd holding its lock."""
    while True:
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.new-", dir=out.parent))
        # a concurrent remove_leftovers may take it before we lock it: then make another
        fd = _lock(tmp, wait=True)
        if fd is not None:
            return tmp, fd


def _two_renames(tmp: Path, out: Path, on_stage: Stage) -> Path:
    """The fallback swap; returns where the old folder now is."""
    old = out.with_name(f".{out.name}.old-" + tmp.name.removeprefix(f".{out.name}.new-"))
    # locked, the old copy is not taken for a dead build's leftover while we are live
    fd = _lock(out, wait=True)
    if fd is None:
        raise OSError(errno.ENOENT, "the folder went away", str(out))
    try:
        os.rename(out, old)
        try:
            on_stage("renamed-old")
            os.rename(tmp, out)
        except BaseException as exc:  # failed or interrupted: the old folder goes back
            try:
                os.rename(old, out)
            except OSError:
                raise UserError(
                    f"cannot write {out}, nor put the previous folder back; "
                    f"it is in {old}: move it back by hand"
                ) from exc
            raise
    finally:
        os.close(fd)
    return old


def _swap(tmp: Path, out: Path, on_stage: Stage) -> Path | None:
    """Put ``tmp`` at ``out``; returns where the old folder now is (None: there was none)."""
    try:
        _exchange(tmp, out)
        return tmp
    except _NoExchange:
        if not os.path.lexists(out):
            os.rename(tmp, out)
            return None
        return _two_renames(tmp, out, on_stage)
    except FileNotFoundError:
        pass  # no out yet
    try:
        os.rename(tmp, out)
        return None
    except OSError as exc:
        if exc.errno not in (errno.ENOTEMPTY, errno.EEXIST):
            raise
    _exchange(tmp, out)  # a concurrent build made out first
    return tmp


def write_folder(files: Mapping[str, str], out: Path, *, on_stage: Stage | None = None) -> None:
    """Replace the folder ``out`` by exactly ``files`` (and the marker), atomically.

    Args:
        files: text of each file, by path relative to ``out`` ("/"-separated);
            written UTF-8 with the newlines as given.
        out: the output folder; its parent is created if need be.
        on_stage: for tests, called with the name of each stage as it is reached:
            "locked", "writing", "written", "renamed-old" (fallback only), "swapped",
            "removed-old".

    Raises:
        UserError: ``out`` fails :func:`check_destination`, or cannot be written.
    """
    stage: Stage = on_stage or (lambda name: None)
    check_destination(out)
    out = out.resolve()
    files = _complete(files)
    for rel in files:
        parts = PurePosixPath(rel).parts
        if not parts or PurePosixPath(rel).is_absolute() or ".." in parts:
            raise ValueError(f"{rel!r} is not a path inside the output folder")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        remove_leftovers(out)
        tmp, fd = _new_folder(out)
    except OSError as exc:
        raise UserError(
            f"cannot write to {out.parent}: {exc.strerror}; choose another --out"
        ) from exc
    swapped = False
    try:
        stage("locked")
        for rel, text in files.items():
            path = tmp / rel
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(text, encoding="utf-8", newline="\n")
            stage("writing")
        os.chmod(tmp, 0o755)
        stage("written")
        old = _swap(tmp, out, stage)
        swapped = True
    except OSError as exc:
        raise UserError(f"cannot write {out}: {exc.strerror}; choose another --out") from exc
    finally:
        os.close(fd)
        if not swapped:  # failed or interrupted: out is as it was, the new folder goes
            shutil.rmtree(tmp, ignore_errors=True)
    stage("swapped")
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)  # what is left, the next build removes
    stage("removed-old")


def _existing_files(root: Path) -> dict[str, bytes]:
    found: dict[str, bytes] = {}
    for folder, dirs, names in os.walk(root):
        dirs[:] = sorted(d for d in dirs if d not in IGNORED_PARTS)
        for name in names:
            if name.endswith(IGNORED_SUFFIXES):
                continue
            path = Path(folder, name)
            found[path.relative_to(root).as_posix()] = path.read_bytes()
    return found


def stale(files: Mapping[str, str], out: Path) -> list[str]:
    """The files of ``out`` that differ from ``files`` (and the marker): changed,
    missing or extra; caches (``__pycache__``, ``.pyc``, ``.nbi``, ``.nbc``) aside.

    Args:
        files: text of each file a build writes, by relative path.
        out: the output folder to compare.

    Returns:
        The stale paths, relative to ``out``, sorted.
    """
    want = _complete(files)
    have = _existing_files(out) if out.is_dir() else {}
    changed = [p for p, text in want.items() if have.get(p) != text.encode()]
    return sorted(changed + [p for p in have if p not in want])


def _lines(text: str) -> list[str]:
    """The lines of ``text``, split at "\\n" only (str.splitlines splits at "\\r" too)."""
    lines = [line + "\n" for line in text.split("\n")]
    if lines[-1] == "\n":
        lines.pop()  # text ends in a newline, or is empty
    else:
        lines[-1] += "\\ No newline at end of file\n"
    return lines


def diff(files: Mapping[str, str], out: Path, limit_lines: int = 200) -> str:
    """A unified diff from ``out`` (``a/``) to what a build would write (``b/``), of the
    stale files; missing and extra files are whole-file adds and removes.

    Args:
        files: text of each file a build writes, by relative path.
        out: the output folder to compare.
        limit_lines: the most lines to show; a last line says how many were left out.

    Returns:
        The diff ("" when ``out`` is up to date), each line ending in "\\n".
    """
    want = _complete(files)
    have = _existing_files(out) if out.is_dir() else {}
    where = out.as_posix().lstrip("/")
    lines: list[str] = []
    for rel in stale(files, out):
        before = have[rel].decode("utf-8", errors="replace") if rel in have else None
        after = want.get(rel)
        lines.append(f"--- a/{where}/{rel}\n" if before is not None else "--- /dev/null\n")
        lines.append(f"+++ b/{where}/{rel}\n" if after is not None else "+++ /dev/null\n")
        hunks = difflib.unified_diff(_lines(before or ""), _lines(after or ""), n=3)
        lines += re.findall(r"[^\n]*\n", "".join(list(hunks)[2:]))
    if len(lines) > limit_lines:
        cut = f"(diff cut here: {len(lines) - limit_lines} of {len(lines)} lines left out)\n"
        lines = lines[:limit_lines] + [cut]
    return "".join(lines)
