"""The output folder under attack: writers killed at every stage, failing renames and
writes, leftovers of dead and live builds, concurrent builds, destinations a build must
not replace, and the diff that ``build --check`` prints."""

from __future__ import annotations

import errno
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import textwrap
import time
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path

import pytest

from spatialgen import output
from spatialgen.errors import UserError
from spatialgen.output import MARKER, MARKER_TEXT

OLD = {"a.txt": "old a\n", "sub/b.txt": "old b\n", MARKER: MARKER_TEXT}
NEW = {"a.txt": "new a\n", "sub/c.txt": "new c\n", "d.txt": "new d\n"}

# Writes argv[2] (JSON) into argv[1], argv[5] times from the clock time argv[6] on; pauses
# for good at the stage argv[3], after saying so on stdout; argv[4] == "1" takes away the
# exchange (the two-rename fallback).
WRITER = textwrap.dedent(
    """
    import json, sys, time
    from pathlib import Path
    from spatialgen import output

    out, files, pause_at, fallback, builds, start = sys.argv[1:]
    if fallback == "1":
        def no_exchange(a, b):
            raise output._NoExchange
        output._exchange = no_exchange

    def on_stage(name):
        if name == pause_at:
            print(name, flush=True)
            time.sleep(600)

    time.sleep(max(0.0, float(start) - time.time()))
    for _ in range(int(builds)):
        output.write_folder(json.loads(files), Path(out), on_stage=on_stage)
    """
)

# Holds an flock on the folder argv[1], as a live build holds its temporary folder.
LOCKER = textwrap.dedent(
    """
    import fcntl, os, sys, time
    fd = os.open(sys.argv[1], os.O_RDONLY | os.O_DIRECTORY)
    fcntl.flock(fd, fcntl.LOCK_EX)
    print("locked", flush=True)
    time.sleep(600)
    """
)


def contents(folder: Path) -> dict[str, str]:
    return {
        p.relative_to(folder).as_posix(): p.read_text(encoding="utf-8")
        for p in folder.rglob("*")
        if p.is_file()
    }


def whole(files: Mapping[str, str]) -> dict[str, str]:
    return {MARKER: MARKER_TEXT, **files}


def beside(out: Path) -> list[str]:
    """What the parent of ``out`` holds: after a clean build, just ``out``."""
    return sorted(os.listdir(out.parent))


def spawn(script: str, *args: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-c", script, *args], stdout=subprocess.PIPE, text=True
    )


@contextmanager
def paused(script: str, *args: str, until: str) -> Iterator[subprocess.Popen[str]]:
    """A process running ``script``, stopped where it prints ``until``; killed after."""
    proc = spawn(script, *args)
    try:
        assert proc.stdout is not None
        assert proc.stdout.readline().strip() == until
        yield proc
    finally:
        proc.kill()
        proc.wait()


@pytest.fixture
def out(tmp_path: Path) -> Path:
    """An output folder holding the complete OLD build, alone in its parent."""
    folder = tmp_path / "parent" / "gen"
    output.write_folder(OLD, folder)
    return folder


# Before the swap a killed writer leaves the old folder, after it the new one; between
# the two renames of the fallback there is none until the next build puts the old back.
EXCHANGE_STAGES = {
    "locked": OLD,
    "writing": OLD,
    "written": OLD,
    "swapped": NEW,
    "removed-old": NEW,
}
FALLBACK_STAGES = {**EXCHANGE_STAGES, "renamed-old": None}


@pytest.mark.parametrize(
    ("fallback", "stage"),
    [("0", s) for s in EXCHANGE_STAGES] + [("1", s) for s in FALLBACK_STAGES],
)
def test_a_writer_killed_at_any_stage_leaves_a_whole_folder(
    out: Path, fallback: str, stage: str
) -> None:
    with paused(WRITER, str(out), json.dumps(NEW), stage, fallback, "1", "0", until=stage) as proc:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        expected = FALLBACK_STAGES[stage]
        if expected is None:
            assert not out.exists()
            output.remove_leftovers(out)
            expected = OLD
        assert contents(out) == whole(expected)
    output.write_folder({"e.txt": "e\n"}, out)
    assert contents(out) == whole({"e.txt": "e\n"})
    assert beside(out) == ["gen"]


def test_out_never_goes_missing_while_builds_swap(out: Path) -> None:
    builds = 30
    proc = spawn(WRITER, str(out), json.dumps(NEW), "-", "0", str(builds), "0")
    seen = 0
    while proc.poll() is None:
        assert (out / MARKER).is_file()  # one path lookup: the folder out is now
        seen += 1
    assert proc.returncode == 0 and seen > builds
    assert contents(out) == whole(NEW)
    assert beside(out) == ["gen"]


def test_a_failing_exchange_leaves_the_old_folder(
    out: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def broken(a: Path, b: Path) -> None:
        raise OSError(errno.EIO, os.strerror(errno.EIO), str(a))

    monkeypatch.setattr(output, "_exchange", broken)
    with pytest.raises(UserError, match="cannot write .*Input/output error"):
        output.write_folder(NEW, out)
    assert contents(out) == OLD
    assert beside(out) == ["gen"]


def no_exchange(a: Path, b: Path) -> None:
    raise output._NoExchange


def test_a_failing_second_rename_puts_the_old_folder_back(
    out: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    rename = os.rename

    def fails_into_out(src: os.PathLike[str], dst: os.PathLike[str]) -> None:
        if ".new-" in Path(src).name and Path(dst) == out:
            raise OSError(errno.EIO, os.strerror(errno.EIO), str(src))
        rename(src, dst)

    monkeypatch.setattr(output, "_exchange", no_exchange)
    monkeypatch.setattr(os, "rename", fails_into_out)
    with pytest.raises(UserError, match="cannot write"):
        output.write_folder(NEW, out)
    assert contents(out) == OLD
    assert beside(out) == ["gen"]


def test_when_the_old_folder_cannot_go_back_the_message_says_where_it_is(
    out: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    rename = os.rename

    def fails_into_out(src: os.PathLike[str], dst: os.PathLike[str]) -> None:
        if Path(dst) == out:
            raise OSError(errno.EIO, os.strerror(errno.EIO), str(src))
        rename(src, dst)

    monkeypatch.setattr(output, "_exchange", no_exchange)
    monkeypatch.setattr(os, "rename", fails_into_out)
    with pytest.raises(UserError, match="move it back by hand") as caught:
        output.write_folder(NEW, out)
    (old,) = [p for p in out.parent.iterdir() if ".old-" in p.name]
    assert str(old) in str(caught.value)
    assert contents(old) == OLD


def test_an_interrupt_between_the_two_renames_puts_the_old_folder_back(
    out: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def interrupt(stage: str) -> None:
        if stage == "renamed-old":
            raise KeyboardInterrupt

    monkeypatch.setattr(output, "_exchange", no_exchange)
    with pytest.raises(KeyboardInterrupt):
        output.write_folder(NEW, out, on_stage=interrupt)
    assert contents(out) == OLD
    assert beside(out) == ["gen"]


def test_the_fallback_swaps_a_whole_folder(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    out = tmp_path / "x.new-y"  # a name like a leftover's
    output.write_folder(OLD, out)
    monkeypatch.setattr(output, "_exchange", no_exchange)
    output.write_folder(NEW, out, on_stage=lambda stage: output.remove_leftovers(out))
    assert contents(out) == whole(NEW)
    assert beside(out) == ["x.new-y"]


def test_a_failing_write_leaves_the_old_folder(out: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    write_text = Path.write_text

    def disk_full_at_c(self: Path, *args: str, **kwargs: str) -> int:
        if self.name == "c.txt":
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(self))
        return write_text(self, *args, **kwargs)

    monkeypatch.setattr(Path, "write_text", disk_full_at_c)
    with pytest.raises(UserError, match="No space left on device"):
        output.write_folder(NEW, out)
    assert contents(out) == OLD
    assert beside(out) == ["gen"]


def test_leftovers_of_dead_builds_are_removed_and_look_alikes_kept(out: Path) -> None:
    parent = out.parent
    for name in (".gen.old-4242", ".gen.new-k1ll3d_x", ".gen.0ld_b1ld", ".gen.emptytmp"):
        (parent / name).mkdir()
    (parent / ".gen.old-4242" / MARKER).write_text(MARKER_TEXT)  # the old code's, same pid
    (parent / ".gen.0ld_b1ld" / MARKER).write_text(MARKER_TEXT)  # the old code's temp
    (parent / ".gen.new-k1ll3d_x" / "half.txt").write_text("ha")
    keep = [".gen.archives", ".gen.new-file", ".gen.new-link", ".genx.new-abc", "backup"]
    (parent / ".gen.archives").mkdir()  # 8 characters, but someone else's files
    (parent / ".gen.archives" / "mine.txt").write_text("mine")
    (parent / ".gen.new-file").write_text("a file, not a folder")
    (parent / "backup").mkdir()
    (parent / "backup" / "x").write_text("x")
    (parent / ".gen.new-link").symlink_to(parent / "backup")
    (parent / ".genx.new-abc").mkdir()
    output.write_folder(NEW, out)
    assert contents(out) == whole(NEW)
    assert beside(out) == sorted(["gen", *keep])
    assert contents(parent / "backup") == {"x": "x"}


def test_a_live_build_keeps_its_folder_and_a_dead_one_loses_it(out: Path) -> None:
    live = out.parent / ".gen.new-l1ve"
    live.mkdir()
    (live / "half.txt").write_text("being written")
    with paused(LOCKER, str(live), until="locked"):
        output.write_folder(NEW, out)
        assert output.remove_leftovers(out) == []
        assert (live / "half.txt").is_file()
    assert output.remove_leftovers(out) == [live]
    assert beside(out) == ["gen"]


def test_an_old_copy_left_with_no_out_is_put_back(tmp_path: Path) -> None:
    out = tmp_path / "gen"
    old = tmp_path / ".gen.old-d3ad"
    output.write_folder(OLD, old)
    assert output.remove_leftovers(out) == [old]
    assert contents(out) == OLD


@pytest.mark.parametrize("existing", [True, False], ids=["replacing", "creating"])
def test_concurrent_builds_both_finish_with_one_whole_folder(
    tmp_path: Path, existing: bool
) -> None:
    out = tmp_path / "gen"
    if existing:
        output.write_folder(OLD, out)
    builds = {"A": {"a.txt": "A\n", "A.txt": "A\n"}, "B": {"a.txt": "B\n", "sub/B.txt": "B\n"}}
    start = str(time.time() + 0.5)  # both at once, after their start-up
    procs = [
        spawn(WRITER, str(out), json.dumps(f), "-", "0", "100", start) for f in builds.values()
    ]
    assert [p.wait(timeout=120) for p in procs] == [0, 0]
    assert contents(out) in [whole(f) for f in builds.values()]
    assert beside(out) == ["gen"]


def test_a_build_that_loses_the_race_to_create_out_replaces_the_winner(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    out = tmp_path / "gen"
    exchange = output._exchange

    def winner_between(a: Path, b: Path) -> None:
        try:
            exchange(a, b)  # fails: no out yet
        finally:
            monkeypatch.setattr(output, "_exchange", exchange)
            output.write_folder(OLD, out)  # a concurrent build creates out just now

    monkeypatch.setattr(output, "_exchange", winner_between)
    output.write_folder(NEW, out)
    assert contents(out) == whole(NEW)
    assert beside(out) == ["gen"]


def test_a_temporary_folder_taken_before_it_is_locked_is_made_again(
    out: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    mkdtemp = tempfile.mkdtemp
    made: list[str] = []

    def taken_at_once(**kwargs: str) -> str:
        made.append(mkdtemp(**kwargs))
        if len(made) == 1:
            output.remove_leftovers(out)  # a concurrent build sees it unlocked
        return made[-1]

    monkeypatch.setattr(tempfile, "mkdtemp", taken_at_once)
    output.write_folder(NEW, out)
    assert len(made) == 2
    assert contents(out) == whole(NEW)
    assert beside(out) == ["gen"]


def test_the_folder_and_its_files(tmp_path: Path) -> None:
    out = tmp_path / "deep" / "gen"
    output.write_folder({"x/é.txt": "π ≈ 3.14\nline\r\n", "y.txt": ""}, out)
    assert (out / "x" / "é.txt").read_bytes() == "π ≈ 3.14\nline\r\n".encode()
    assert (out / "y.txt").read_bytes() == b""
    assert (out / MARKER).read_text() == MARKER_TEXT
    assert out.stat().st_mode & 0o777 == 0o755
    with pytest.raises(ValueError, match="not a path inside"):
        output.write_folder({"../escape.txt": "x"}, out)
    assert not (tmp_path / "deep" / "escape.txt").exists()


# check_destination: each guard, and what it lets through


def refused(out: Path, match: str, keep: tuple[Path, ...] = ()) -> None:
    with pytest.raises(UserError, match=match) as caught:
        output.check_destination(out, keep=keep)
    assert "\n" not in str(caught.value)


def test_the_current_directory_and_what_contains_it_are_refused(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    (tmp_path / "a" / "b").mkdir(parents=True)
    monkeypatch.chdir(tmp_path / "a" / "b")
    for out in (Path("."), Path(".."), tmp_path / "a", tmp_path):
        refused(out, "is or contains the current directory")
    output.check_destination(Path("gen"))


def test_a_root_and_the_home_folder_are_refused(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    refused(Path("/"), "is a filesystem root")
    home = tmp_path / "home" / "me"
    home.mkdir(parents=True)
    monkeypatch.setenv("HOME", str(home))
    for out in (Path("~").expanduser(), home, tmp_path / "home"):
        refused(out, "is or contains your home folder")
    output.check_destination(home / "gen")


def test_a_file_and_a_mount_point_are_refused(tmp_path: Path) -> None:
    (tmp_path / "file").write_text("x")
    refused(tmp_path / "file", "is a file, not a folder")
    if not os.path.ismount("/proc"):
        pytest.skip("no mount point to try")
    refused(Path("/proc"), "is a mount point")


def test_a_folder_of_other_files_is_refused_and_left_as_it_was(tmp_path: Path) -> None:
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "thesis.tex").write_text("years of work")
    refused(mine, f"holds files that spatialgen did not write \\(no {MARKER}\\)")
    with pytest.raises(UserError):
        output.write_folder(NEW, mine)
    assert contents(mine) == {"thesis.tex": "years of work"}
    (tmp_path / "empty").mkdir()
    for fine in (tmp_path / "empty", tmp_path / "new", tmp_path / "new" / "deeper"):
        output.check_destination(fine)


def test_a_kept_path_inside_out_is_refused(out: Path) -> None:
    spec = out / "ops" / "spec.py"
    spec.parent.mkdir()
    spec.write_text("# the user's spec")
    refused(out, "contains .*spec.py, which a build would delete", keep=(spec,))
    refused(out.parent, "which a build would delete", keep=(spec,))
    output.check_destination(out, keep=(out.parent / "spec.py",))


def test_an_unwritable_parent_is_refused(tmp_path: Path) -> None:
    (tmp_path / "file").write_text("x")
    refused(tmp_path / "file" / "sub" / "gen", "is not a writable folder")
    if os.geteuid() == 0:
        pytest.skip("root writes into read-only folders")
    locked = tmp_path / "locked"
    locked.mkdir(mode=0o555)
    refused(locked / "gen", "is not a writable folder")


# stale and diff


def test_stale_names_changed_missing_and_extra_files_and_skips_caches(out: Path) -> None:
    assert output.stale(OLD, out) == []
    for cache in ("__pycache__/a.cpython-311.pyc", "sub/k.nbi", "sub/k.nbc", "x.pyc"):
        (out / cache).parent.mkdir(exist_ok=True)
        (out / cache).write_bytes(b"\0")
    assert output.stale(OLD, out) == []
    assert output.stale({"a.txt": "old a\n", "sub/b.txt": "old b\n"}, out) == []  # the marker
    assert output.stale(NEW, out) == ["a.txt", "d.txt", "sub/b.txt", "sub/c.txt"]
    assert output.stale(NEW, out.parent / "none") == sorted([MARKER, *NEW])
    assert output.diff(OLD, out) == ""


def test_the_diff_shows_changes_adds_and_removes(
    out: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(out.parent)
    (Path("gen") / "a.txt").write_text("1\n2\n3\n")
    files = {"a.txt": "1\ntwo\n3", "new.txt": "n\n", "sub/b.txt": "old b\n"}
    (Path("gen") / "extra.txt").write_text("e\n")
    assert output.diff(files, Path("gen")) == textwrap.dedent(
        """\
        --- a/gen/a.txt
        +++ b/gen/a.txt
        @@ -1,3 +1,3 @@
         1
        -2
        -3
        +two
        +3
        \\ No newline at end of file
        --- a/gen/extra.txt
        +++ /dev/null
        @@ -1 +0,0 @@
        -e
        --- /dev/null
        +++ b/gen/new.txt
        @@ -0,0 +1 @@
        +n
        """
    )


@pytest.mark.skipif(shutil.which("patch") is None, reason="needs GNU patch")
def test_the_diff_applies_with_patch(out: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(out.parent)
    (out / "gone.txt").write_text("g\n")
    files = {"a.txt": "x\ny\n", "sub/c.txt": "c", "z/new.txt": "1\n2\n"}
    patch = output.diff(files, Path("gen"))
    subprocess.run(["patch", "-p1", "-s"], input=patch, text=True, cwd=out.parent, check=True)
    assert contents(out) == whole(files)


def test_a_long_diff_is_cut_and_says_how_much_was_left_out(out: Path) -> None:
    files = {**OLD, "big.txt": "".join(f"{i}\n" for i in range(500))}
    full = output.diff(files, out, limit_lines=10**6).splitlines(keepends=True)
    cut = output.diff(files, out, limit_lines=50).splitlines(keepends=True)
    assert cut[:50] == full[:50]
    assert cut[50:] == [f"(diff cut here: {len(full) - 50} of {len(full)} lines left out)\n"]
    one_line = {**OLD, "f.txt": "a\rb\x0cc\u2028d\n"}  # breaks for str.splitlines, not here
    assert output.diff(one_line, out, limit_lines=3).endswith(
        "@@ -0,0 +1 @@\n(diff cut here: 1 of 4 lines left out)\n"
    )
