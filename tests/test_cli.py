"""The command line: builds, checks, reports, and what bad input gets."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from spatialgen import cli, pipeline
from spatialgen.pipeline import BuildConfig

REPO = Path(__file__).resolve().parents[1]


def run(*args: str, cwd: Path | None = None, env: dict[str, str] | None = None):
    """Run the installed console script as a user would."""
    return subprocess.run(
        [sys.executable, "-m", "spatialgen.cli", *args],
        capture_output=True, text=True, cwd=cwd, env=env, check=False,
    )  # fmt: skip


def snapshot(root: Path) -> dict[str, bytes]:
    return {
        p.relative_to(root).as_posix(): p.read_bytes()
        for p in sorted(root.rglob("*"))
        if p.is_file() and "__pycache__" not in p.parts
    }


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("build") / "generated"
    done = run("build", "--out", str(out))
    assert done.returncode == 0, done.stderr
    return out


def test_build_writes_every_target_the_listing_and_the_report(built: Path) -> None:
    files = snapshot(built)
    for rel in ("python/spatialkernels/__init__.py", "python/spatialkernels/python.py",
                "python/spatialkernels/numba.py", "c/spatialkernels.h", "c/spatialkernels.c",
                "ops.md", "report.md"):  # fmt: skip
        assert rel in files, rel


def test_build_is_deterministic_across_hash_seeds(built: Path, tmp_path: Path) -> None:
    # sympy and dict orders must not leak into the output: another process with
    # another hash seed writes the same bytes.
    env = dict(os.environ, PYTHONHASHSEED="12345")
    done = run("build", "--out", str(tmp_path / "again"), env=env)
    assert done.returncode == 0, done.stderr
    assert snapshot(tmp_path / "again") == snapshot(built)


def test_committed_generated_folder_is_current() -> None:
    # The golden set: `spatialgen build` regenerates it; this names what is stale.
    config = BuildConfig(out=REPO / "generated")
    stale = pipeline.check(pipeline.build(config), config)
    assert stale == [], f"stale files in generated/ (run `spatialgen build`): {stale}"


def test_check_lists_stale_files_and_exits_1(built: Path, tmp_path: Path) -> None:
    out = tmp_path / "g"
    assert run("build", "--out", str(out)).returncode == 0
    (out / "c" / "spatialkernels.c").write_text("/* edited */\n")
    (out / "extra.txt").write_text("not ours\n")
    done = run("build", "--check", "--out", str(out))
    assert done.returncode == 1
    assert "c/spatialkernels.c" in done.stdout and "extra.txt" in done.stdout
    assert run("build", "--out", str(out)).returncode == 0
    assert run("build", "--check", "--out", str(out)).returncode == 0


def test_subset_of_ops_and_targets(tmp_path: Path) -> None:
    out = tmp_path / "g"
    done = run("build", "--out", str(out), "--ops", "qv_apply,ht_apply", "--targets", "c")
    assert done.returncode == 0, done.stderr
    files = snapshot(out)
    assert "c/spatialkernels.c" in files and "python/spatialkernels/python.py" not in files
    source = files["c/spatialkernels.c"].decode()
    assert "void spatialkernels_qv_apply(" in source and "void spatialkernels_ht_apply(" in source
    assert "void spatialkernels_qv_compose(" not in source


@pytest.mark.parametrize(
    ("args", "says"),
    [
        (("build", "--ops", "no_such_op"), "unknown operation no_such_op"),
        (("build", "--targets", "fortran"), "unknown target fortran"),
        (("build", "--spec", "missing_spec.py"), "does not exist"),
        (("build", "--convention", "cheap"), "invalid choice"),
        (("schedule-nothing",), "invalid choice"),
        (("report", "--format", "xml"), "invalid choice"),
    ],
)
def test_bad_input_is_one_line_exit_2_and_writes_nothing(
    tmp_path: Path, args: tuple[str, ...], says: str
) -> None:
    done = run(*args, "--out", str(tmp_path / "out")) if args[0] == "build" else run(*args)
    assert done.returncode == 2
    assert says in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1, done.stderr
    assert "Traceback" not in done.stderr
    assert not (tmp_path / "out").exists()


SPEC_CASES = {
    "raises.py": ("raise RuntimeError('boom')\n", "failed to import: RuntimeError: boom"),
    "empty.py": ("x = 1\n", "declares no operation"),
    "unannotated.py": (
        "from spatialgen.spec import operation, Vec3\n"
        "@operation()\ndef f(v) -> Vec3:\n    return v\n",
        "must be annotated with a layout",
    ),
    "wrong_size.py": (
        "from spatialgen.spec import operation, Vec3, Scalar\n"
        "@operation()\ndef f(v: Vec3) -> Scalar:\n    return v\n",
        "declared Scalar (1 values) but the body returned 3",
    ),
    "bad_name.py": (
        "from spatialgen.spec import operation, Vec3\n"
        "@operation()\ndef f(double: Vec3) -> Vec3:\n    return double\n",
        "parameter 'double' is a C or C++ keyword",
    ),
}


@pytest.mark.parametrize("name", sorted(SPEC_CASES))
def test_ill_formed_spec_files(tmp_path: Path, name: str) -> None:
    text, says = SPEC_CASES[name]
    spec = tmp_path / name
    spec.write_text(text)
    done = run("build", "--spec", str(spec), "--out", str(tmp_path / "out"))
    assert done.returncode == 2, done.stderr
    assert says in done.stderr
    assert "Traceback" not in done.stderr
    assert not (tmp_path / "out").exists()


def test_unwritable_output_folder(tmp_path: Path) -> None:
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    done = run("build", "--out", str(blocker / "generated"))
    assert done.returncode == 2
    assert "cannot write" in done.stderr and "Traceback" not in done.stderr


def test_refuses_a_folder_it_did_not_write(tmp_path: Path) -> None:
    (tmp_path / "mine.txt").write_text("keep me\n")
    done = run("build", "--out", str(tmp_path))
    assert done.returncode == 2
    assert (tmp_path / "mine.txt").read_text() == "keep me\n"


def test_failed_build_leaves_previous_output_intact(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    out = tmp_path / "g"
    assert cli.main(["build", "--out", str(out), "--targets", "c"]) == 0
    before = snapshot(out)
    assert cli.main(["build", "--out", str(out), "--ops", "nope"]) == 2
    assert snapshot(out) == before

    calls = {"n": 0}
    real_write = Path.write_text

    def failing_write(self: Path, *args: object, **kwargs: object) -> int:
        if out.parent in self.parents:  # the output folder, not the verification folder
            calls["n"] += 1
            if calls["n"] == 3:  # fail in the middle of writing the new files
                raise OSError(28, "No space left on device")
        return real_write(self, *args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(Path, "write_text", failing_write)
    assert cli.main(["build", "--out", str(out)]) == 2
    monkeypatch.undo()
    assert snapshot(out) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["g"]  # no temporary left


@pytest.mark.parametrize("command", [(), ("build",), ("report",), ("ops",)])
def test_help(command: tuple[str, ...]) -> None:
    done = run(*command, "--help")
    assert done.returncode == 0
    assert "usage: spatialgen" in done.stdout


def test_report_json_has_one_object_per_cell() -> None:
    done = run("report", "--format", "json")
    assert done.returncode == 0, done.stderr
    cells = json.loads(done.stdout)
    keys = {"operation", "representation", "quantity", "paper", "derived", "verdict", "reason"}
    assert cells and all(keys <= set(c) for c in cells)
    # 6 summary rows x 2 representations x (mul, add, sqrt, procs, cycles)
    assert sum(c["table"] == "summary" for c in cells) == 60
    assert {c["quantity"] for c in cells} >= {"mul", "add", "sqrt", "procs", "cycles", "trig"}


def test_report_markdown_and_ops_listing() -> None:
    done = run("report")
    assert done.returncode == 0 and "Section 4.4" in done.stdout
    done = run("ops")
    assert done.returncode == 0
    assert "`qv_apply`" in done.stdout and "15 mul, 15 add" in done.stdout


def test_schedule_prints_the_listing_and_draws_the_chart(tmp_path: Path) -> None:
    plot = tmp_path / "qv_apply.svg"
    done = run("schedule", "qv_apply", "--procs", "9", "--plot", str(plot))
    assert done.returncode == 0, done.stderr
    assert "qv_apply: 9 processors, 5 cycles" in done.stdout
    assert "proved optimal" in done.stdout
    assert plot.read_text().startswith("<svg") or "<svg" in plot.read_text()[:200]
    done = run("schedule", "qv_apply", "--procs", "2", "--json")
    assert json.loads(done.stdout)["processors"] == 2


@pytest.mark.parametrize(
    ("args", "says"),
    [
        (("--procs", "0"), "whole number of processors >= 1"),
        (("--procs", "-3"), "whole number of processors >= 1"),
        (("--procs", "2.5"), "whole number of processors >= 1"),
        (("--procs", "2", "--profile", "fast"), "no latency profile 'fast'"),
        (("--procs", "2", "--plot", "chart.pdf"), "the formats are .svg and .png"),
    ],
)
def test_schedule_bad_input(tmp_path: Path, args: tuple[str, ...], says: str) -> None:
    done = run("schedule", "qv_apply", *args, cwd=tmp_path)
    assert done.returncode == 2 and says in done.stderr and "Traceback" not in done.stderr
    assert list(tmp_path.iterdir()) == []


def test_schedule_unknown_operation_and_ill_formed_profile(tmp_path: Path) -> None:
    done = run("schedule", "no_such_op", "--procs", "2")
    assert done.returncode == 2 and "unknown operation 'no_such_op'" in done.stderr
    profile = tmp_path / "slow.toml"
    profile.write_text('name = "slow"\n[latency]\nadd = 0\n')
    done = run("schedule", "qv_apply", "--procs", "2", "--profile", str(profile))
    assert done.returncode == 2 and "ill-formed latency profile" in done.stderr
    profile.write_text(
        'name = "slow"\n[latency]\nadd = 2\nmul = 3\ndiv = 9\nsqrt = 9\ntrig = 20\ncmp = 1\n'
    )
    done = run("schedule", "qv_apply", "--procs", "2", "--profile", str(profile))
    assert done.returncode == 0 and "(slow latencies)" in done.stdout


def test_build_schedules_on_the_papers_and_the_given_processors(tmp_path: Path) -> None:
    out = tmp_path / "g"
    done = run("build", "--out", str(out), "--ops", "qv_apply,ht_from_qv", "--procs", "3")
    assert done.returncode == 0, done.stderr
    names = sorted(p.name for p in (out / "schedules").iterdir())
    assert names == ["ht_from_qv_p3.json", "ht_from_qv_p3.txt", "qv_apply_p3.json",
                     "qv_apply_p3.txt", "qv_apply_p9.json", "qv_apply_p9.txt"]  # fmt: skip
    assert "def qv_apply_p9(" in (out / "python/spatialkernels/scheduled.py").read_text()
    assert "void spatialkernels_qv_apply_p3(" in (out / "c/spatialkernels_scheduled.c").read_text()
    assert run("build", "--out", str(out), "--procs", "0").returncode == 2


def test_bench_is_reachable_from_the_command(tmp_path: Path) -> None:
    done = run("bench", "--n", "32", "--repeats", "1", "--sample-seconds", "0.0001",
               "--ops", "qv_apply", "--out", str(tmp_path / "bench"))  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "HT/QV" in (tmp_path / "bench" / "bench.md").read_text()
    done = run("bench", "--ops", "no_such_kernel")
    assert done.returncode == 2 and "unknown kernel no_such_kernel" in done.stderr
    # a missing prerequisite is one line and exit 2, not a traceback
    done = run("bench", "--n", "32", "--ops", "qv_apply", "--out", str(tmp_path / "b2"),
               env={**os.environ, "CC": "no-such-compiler-here"})  # fmt: skip
    assert done.returncode == 2 and done.stderr.count("\n") == 1, done.stderr
    assert "$CC is 'no-such-compiler-here'" in done.stderr


@pytest.mark.parametrize(("args", "message"), [
    (["--n", "0"], "--n takes element counts of at least 1"),
    (["--repeats", "0"], "--repeats 0: take at least 1 sample"),
    (["--sample-seconds", "nan"], "--sample-seconds nan: give a duration"),
    (["--sample-seconds", "-1"], "--sample-seconds -1.0: give a duration"),
    (["--out", "{file}"], "is a file, not a folder"),
    (["--out", "{file}/sub"], "is not a writable folder"),
    (["--ops", "qv_apply,nope"], "unknown kernel nope; the kernels: ht_apply,"),
])  # fmt: skip
def test_bench_refuses_bad_arguments_before_timing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch,
    args: list[str], message: str,
) -> None:  # fmt: skip
    """One line and exit 2, and nothing timed (``run`` is never reached)."""
    from spatialgen.bench import command

    monkeypatch.setattr(command, "run", lambda *a, **k: pytest.fail("ran the bench"))
    (tmp_path / "file").write_text("")
    argv = [a.format(file=tmp_path / "file") for a in args]
    assert command.main(["--out", str(tmp_path / "b"), *argv]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err, err


@pytest.mark.parametrize(
    "error", [MemoryError(), PermissionError(13, "Permission denied", "/r/bench.md")]
)
def test_bench_failure_while_timing_or_writing_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch,
    error: Exception,
) -> None:  # fmt: skip
    from spatialgen.bench import command

    def fail(*args: object, **kwargs: object) -> None:
        raise error

    monkeypatch.setattr(command, "run", fail)
    assert command.main(["--n", "10", "--out", str(tmp_path / "b")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and ("not enough memory" in err
                                      or "Permission denied: /r/bench.md" in err), err


@pytest.mark.parametrize("command", [["build", "--out", "{tmp}/o"], ["drift", "--quick"]])
@pytest.mark.parametrize("value", ["-1", "x", "1.5"])
def test_a_bad_seed_is_a_usage_error(tmp_path: Path, command: list[str], value: str) -> None:
    """numpy refuses a negative seed with a traceback; the parser says what it takes."""
    done = run(*[c.format(tmp=tmp_path) for c in command], "--seed", value)
    assert done.returncode == 2 and "Traceback" not in done.stderr, done.stderr
    assert f"--seed: takes a whole number >= 0, not '{value}'" in done.stderr
    assert not (tmp_path / "o").exists()
