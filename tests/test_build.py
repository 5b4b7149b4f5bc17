"""One build: every form verified from the files as written, names that cannot
collide, output that does not depend on the machine or the random inputs, and bad
input of every kind refused before anything is written (issues 8 and 9)."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from spatialgen import pipeline
from spatialgen.emit import EmitContext, emit
from spatialgen.errors import UserError, VerificationError
from spatialgen.pipeline import BuildConfig
from spatialgen.spec import load_spec_file
from spatialgen.verify import verify

REPO = Path(__file__).resolve().parents[1]

# A spec of two operations with a numpy reference each, in the README's style.
SPEC = '''
import numpy as np
from spatialgen.spec import Vec3, Scalar, operation

def _dot(a, b):
    return np.einsum("ni,ni->n", a, b)[:, None]

def _scale(a, s):
    return a * s

@operation(reference=_dot)
def {dot}({a}: Vec3, {b}: Vec3) -> Scalar:
    """{doc}"""
    return [{a}[0] * {b}[0] + {a}[1] * {b}[1] + {a}[2] * {b}[2]]

@operation(reference=_scale)
def {scale}({a}: Vec3, s: Scalar) -> Vec3:
    """Scale a vector."""
    return {a} * s
'''


def write_spec(path: Path, dot: str = "dot", scale: str = "scale", a: str = "a", b: str = "b",
               doc: str = "Dot product.") -> Path:  # fmt: skip
    path.write_text(SPEC.format(dot=dot, scale=scale, a=a, b=b, doc=doc))
    return path


def run(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "spatialgen.cli", *args], cwd=cwd,
                          capture_output=True, text=True, check=False)  # fmt: skip


def one_line_error(done: subprocess.CompletedProcess[str], status: int, says: str) -> None:
    assert done.returncode == status, done.stderr
    assert says in done.stderr, done.stderr
    assert len(done.stderr.strip().splitlines()) == 1, done.stderr
    assert "Traceback" not in done.stderr


# ---- portable output -------------------------------------------------------------------------


def test_output_does_not_depend_on_the_random_inputs(tmp_path: Path) -> None:
    """Verification and the simulated schedules draw other inputs (another seed); the
    files are byte-identical, so no measured figure reaches them."""
    a = pipeline.build(BuildConfig(out=tmp_path / "a", seed=0, cases=300))
    b = pipeline.build(BuildConfig(out=tmp_path / "b", seed=12345, cases=300))
    assert a.files == b.files
    assert "report.md" in a.files and len(a.files) > 40


def test_check_prints_a_unified_diff(tmp_path: Path) -> None:
    spec = write_spec(tmp_path / "ops.py")
    out = tmp_path / "out"
    assert run("build", "--spec", str(spec), "--out", str(out), "--cases", "50").returncode == 0
    path = out / "python" / "spatialkernels" / "python.py"
    path.write_text(path.read_text().replace("Dot product.", "Dot product, edited."))
    done = run("build", "--check", "--spec", str(spec), "--out", str(out), "--cases", "50")
    assert done.returncode == 1
    assert f"--- a/{str(out).lstrip('/')}/python/spatialkernels/python.py" in done.stdout
    assert "-    Dot product, edited." in done.stdout and "+    Dot product." in done.stdout


# ---- every form verified ---------------------------------------------------------------------


def test_every_written_function_is_verified(tmp_path: Path) -> None:
    """A full build writes scalar, float32, batch, gufunc and scheduled forms in three
    targets; the verification names each form of each kernel."""
    result = pipeline.build(BuildConfig(out=tmp_path / "g", cases=50))
    text = "\n".join(result.verified)
    assert "not verified" not in text
    forms = ("c batch", "c scalar", "c scheduled", "numba gufunc", "numba gufunc_parallel",
             "numba scalar", "numba scheduled", "python scalar", "python scheduled")  # fmt: skip
    for form in forms:
        assert form in text, form
    assert len(result.verified) == len(result.kernels)


@pytest.mark.parametrize(
    ("path", "symbol", "form"),
    [
        ("python/spatialkernels/python.py", "def dot(", "python scalar"),
        ("python/spatialkernels/batch.py", "def _dot_f32(", "numba gufunc"),
        ("c/spatialkernels_batch.c", "void spatialkernels_dot_batch_f32(", "c batch"),
        ("c/spatialkernels_batch.c", "void spatialkernels_dot_f32(", "c scalar"),
        ("c/spatialkernels.c", "void spatialkernels_dot(", "c scalar"),
    ],
)
def test_a_wrong_form_fails_verification_naming_it(
    tmp_path: Path, path: str, symbol: str, form: str
) -> None:
    """Corrupt one function of one file: verification names that function and form."""
    ops = load_spec_file(write_spec(tmp_path / "ops.py"))
    units = pipeline.schedule_kernels([pipeline.compile_operation(op) for op in ops],
                                      [pipeline.compile_operation(op).kernel for op in ops],
                                      None)  # fmt: skip
    emission = emit(units, EmitContext("spatialkernels", "paper"), ("python", "numba", "c"))
    folder = tmp_path / "build"
    for rel, text in emission.files.items():
        if rel == path:  # the first product of the function becomes a sum
            head, _, body = text.partition(symbol)
            # a[0] * b[0] in C, _a_0 * _b_0 (the values loaded first) in Python
            text = head + symbol + re.sub(r"(\[0\]|_0) \* ", r"\1 + ", body, count=1)
        (folder / rel).parent.mkdir(parents=True, exist_ok=True)
        (folder / rel).write_text(text)
    refs = pipeline.references_of(ops)
    with pytest.raises(VerificationError, match=rf"\({form},") as err:
        verify(folder, emission.entries, {op.name: op for op in ops}, refs, "spatialkernels",
               200, 0)  # fmt: skip
    assert "dot" in str(err.value) and "worst at" in str(err.value)


def test_an_operation_without_a_reference_is_refused(tmp_path: Path) -> None:
    spec = tmp_path / "ops.py"
    spec.write_text("from spatialgen.spec import Vec3, operation\n"
                    "@operation()\ndef twice(v: Vec3) -> Vec3:\n    return v * 2\n")  # fmt: skip
    one_line_error(run("build", "--spec", str(spec), "--out", str(tmp_path / "o")), 2,
                   "has no reference")  # fmt: skip
    assert not (tmp_path / "o").exists()


# ---- names -----------------------------------------------------------------------------------


def test_parameters_named_like_temporaries_build(tmp_path: Path) -> None:
    spec = write_spec(tmp_path / "ops.py", a="t0", b="t1")
    done = run("build", "--spec", str(spec), "--out", str(tmp_path / "o"), "--cases", "50")
    assert done.returncode == 0, done.stderr
    assert "dot: verified" in done.stdout


@pytest.mark.parametrize(
    ("names", "says"),
    [
        ({"scale": "dot_parallel"}, "'dot' and 'dot_parallel' clash"),
        ({"scale": "dot_f32"}, "'dot' and 'dot_f32' clash"),
        ({"scale": "dot_batch"}, "'dot' and 'dot_batch' clash"),
        ({"scale": "dot_p3"}, "'dot' and 'dot_p3' clash"),
        ({"dot": "sqrt"}, "'sqrt' is a C library name"),
        ({"a": "input"}, "parameter 'input' is a Python builtin"),
        ({"dot": "main"}, "'main' is a C library name"),
        ({"dot": "template"}, "'template' is a C or C++ keyword"),
        ({"a": "restrict"}, "parameter 'restrict' is a C or C++ keyword"),
    ],
)
def test_names_that_collide_are_refused(tmp_path: Path, names: dict[str, str], says: str) -> None:
    spec = write_spec(tmp_path / "ops.py", **names)
    one_line_error(run("build", "--spec", str(spec), "--out", str(tmp_path / "o")), 2, says)
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("package", ["math", "numpy", "json", "_private", "double", "2x"])
def test_package_names_that_shadow_are_refused(tmp_path: Path, package: str) -> None:
    done = run("build", "--out", str(tmp_path / "o"), "--package", package)
    one_line_error(done, 2, f"--package {package!r}")
    assert not (tmp_path / "o").exists()


# ---- destructive defaults and bad flags ------------------------------------------------------


@pytest.fixture
def existing(tmp_path: Path) -> Path:
    """A folder written by an earlier build, to check that nothing touches it."""
    spec = write_spec(tmp_path / "ops.py")
    out = tmp_path / "out"
    done = run("build", "--spec", str(spec), "--out", str(out), "--cases", "50")
    assert done.returncode == 0, done.stderr
    return out


def _snapshot(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file() and "__pycache__" not in p.parts}  # fmt: skip


@pytest.mark.parametrize(
    ("args", "says"),
    [
        (("--ops", ""), "--ops names no operation"),
        (("--ops", ","), "--ops names no operation"),
        (("--cases", "0"), "--cases"),
        (("--cases", "-5"), "--cases"),
        (("--procs", "0"), "--procs"),
        (("--targets", ""), "unknown target"),
    ],
)
def test_bad_flags_leave_the_folder_untouched(
    existing: Path, args: tuple[str, ...], says: str
) -> None:
    before = _snapshot(existing)
    spec = existing.parent / "ops.py"
    done = run("build", "--spec", str(spec), "--out", str(existing), *args)
    one_line_error(done, 2, says)
    assert _snapshot(existing) == before


def test_a_spec_build_needs_out(tmp_path: Path) -> None:
    spec = write_spec(tmp_path / "ops.py")
    one_line_error(run("build", "--spec", str(spec), cwd=tmp_path), 2, "--spec needs --out")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ops.py"]


def test_a_spec_inside_its_out_folder_is_kept(existing: Path) -> None:
    spec = existing / "ops.py"
    spec.write_text((existing.parent / "ops.py").read_text())
    before = _snapshot(existing)
    one_line_error(run("build", "--spec", str(spec), "--out", str(existing)), 2, str(spec))
    assert _snapshot(existing) == before


def test_out_dot_is_refused(tmp_path: Path) -> None:
    spec = write_spec(tmp_path / "ops.py")
    one_line_error(run("build", "--spec", "ops.py", "--out", ".", cwd=tmp_path), 2, "--out")
    assert sorted(p.name for p in tmp_path.iterdir()) == [spec.name]


# ---- a spec is Python: its failures are the user's -------------------------------------------


BAD_SPECS = {
    "body_raises": (
        "from spatialgen.spec import Vec3, operation\n"
        "@operation(reference=lambda v: v)\ndef f(v: Vec3) -> Vec3:\n"
        "    return 1 / 0\n",
        2,
        "its body raised ZeroDivisionError",
    ),  # fmt: skip
    "reference_raises": (
        "from spatialgen.spec import Vec3, operation\n"
        "def ref(v):\n    raise KeyError('x')\n"
        "@operation(reference=ref)\ndef f(v: Vec3) -> Vec3:\n    return v * 2\n",
        2,
        "the reference of 'f' raised KeyError",
    ),  # fmt: skip
    "reference_shape": (
        "from spatialgen.spec import Vec3, operation\n"
        "@operation(reference=lambda v: v[:, :2])\ndef f(v: Vec3) -> Vec3:\n"
        "    return v * 2\n",
        2,
        "it must return (2000, 3)",
    ),  # fmt: skip
    "exits": ("import sys\nsys.exit(0)\n", 2, "called sys.exit(0)"),
    "interrupted": ("raise KeyboardInterrupt\n", 130, "interrupted"),
}


@pytest.mark.parametrize("name", sorted(BAD_SPECS))
@pytest.mark.parametrize("command", ["build", "ops", "schedule"])
def test_a_failing_spec_is_one_line_and_writes_nothing(
    tmp_path: Path, name: str, command: str
) -> None:
    text, status, says = BAD_SPECS[name]
    spec = tmp_path / "ops.py"
    spec.write_text(text)
    args = {
        "build": ("build", "--spec", str(spec), "--out", str(tmp_path / "o")),
        "ops": ("ops", "--spec", str(spec)),
        "schedule": ("schedule", "f", "--procs", "2", "--spec", str(spec)),
    }[command]
    done = run(*args)
    if command != "build" and "reference" in name:  # ops and schedule call no reference
        assert done.returncode == 0, done.stderr
        return
    one_line_error(done, status, says)
    assert not (tmp_path / "o").exists()


def test_ctrl_c_during_a_build_is_exit_130_and_writes_nothing(tmp_path: Path) -> None:
    """Ctrl-C while the build verifies (the reference announces itself, then waits):
    one line, exit 130, nothing written."""
    marker = tmp_path / "verifying"
    spec = tmp_path / "ops.py"
    spec.write_text(
        "import pathlib, time\n"
        "from spatialgen.spec import Vec3, operation\n"
        "def ref(v):\n"
        f"    pathlib.Path({str(marker)!r}).write_text('')\n"
        "    time.sleep(60)\n"
        "    return v * 2\n"
        "@operation(reference=ref)\ndef twice(v: Vec3) -> Vec3:\n    return v * 2\n"
    )
    out = tmp_path / "o"
    # a Ctrl-C reaches the build even when this run was started in the background, where
    # a shell starts it with SIGINT ignored (and a child inherits that)
    command = [sys.executable, "-m", "spatialgen.cli", "build", "--spec", str(spec),
               "--out", str(out)]  # fmt: skip
    proc = subprocess.Popen(command, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.monotonic() + 300
    while not marker.exists():
        assert proc.poll() is None, proc.communicate()[1]
        assert time.monotonic() < deadline, "the build never reached verification"
        time.sleep(0.1)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ops.py", "verifying"]


@pytest.mark.parametrize(
    "doc", ['Ends with three quotes: """', "A backslash \\\\ and \\\\n", "A C comment end */ here"]
)
def test_docstrings_are_escaped_for_every_target(tmp_path: Path, doc: str) -> None:
    spec = tmp_path / "ops.py"
    text = SPEC.format(dot="dot", scale="scale", a="a", b="b", doc="{doc}")
    spec.write_text(text.replace('"""{doc}"""', "r'''" + doc.replace("'", "") + "'''"))
    done = run("build", "--spec", str(spec), "--out", str(tmp_path / "o"), "--cases", "50")
    assert done.returncode == 0, done.stderr


# ---- the scalar kernels check their arguments ------------------------------------------------


@pytest.mark.parametrize("module", ["numba", "python"])
def test_scalar_kernels_refuse_bad_arrays(module: str) -> None:
    """A short, long, integer, two-dimensional, scalar or (an output) read-only argument
    is a ValueError before any memory is touched (under Numba too, not a typing error)."""
    script = textwrap.dedent(f"""
        import numpy as np
        from spatialkernels.{module} import ht_compose, puma_ik
        T = np.array([1.0, 0, 0, 0, 1, 0, 0, 0, 0])
        for out in (np.zeros(2), np.zeros(10), np.zeros(9, dtype=np.int64)):
            try:
                ht_compose(T, T, out)
            except ValueError as e:
                assert "ht_compose: expected T: 9" in str(e), e
            else:
                raise SystemExit(f"accepted {{out.dtype}} {{out.shape}}")
        try:
            ht_compose(T[:5], T, np.zeros(9))
        except ValueError:
            pass
        else:
            raise SystemExit("read past a short input")
        frozen = np.zeros(9)
        frozen.flags.writeable = False
        for args in ((T.reshape(3, 3), T, np.zeros(9)), (T, T, np.zeros((3, 3))),
                     (T, T, frozen), (T, [T], np.zeros(9)), (1.0, T, np.zeros(9)),
                     (T, None, np.zeros(9))):
            try:
                ht_compose(*args)
            except ValueError as e:
                assert "ht_compose: expected T: 9" in str(e) or "read-only" in str(e), e
            else:
                raise SystemExit(f"accepted {{args}}")
            assert not frozen.any()
        pose = np.array([1.0, 0, 0, 0, 0.5, 0.1, 0.4])
        for config in ([1.0, 0.0, 1.0], [1.0, 1.0, 2.0]):
            try:
                puma_ik(pose, np.array(config), np.zeros(6), np.zeros(2))
            except ValueError as e:
                assert "must be +1.0 or -1.0" in str(e), e
            else:
                raise SystemExit(f"accepted config {{config}}")
        try:
            puma_ik(pose, np.ones((3, 1)), np.zeros(6), np.zeros(2))
        except ValueError as e:
            assert "puma_ik: expected" in str(e), e
        else:
            raise SystemExit("accepted a 2-D config")
        print("ok")
    """)
    env = dict(os.environ, PYTHONPATH=str(REPO / "generated" / "python"))
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          env=env, check=False)  # fmt: skip
    assert done.returncode == 0 and done.stdout.strip() == "ok", done.stderr + done.stdout


def test_pure_python_refuses_a_boolean_config() -> None:
    from spatialkernels.python import puma_ik

    with pytest.raises(ValueError, match="config"):
        puma_ik([1.0, 0, 0, 0, 0.5, 0.1, 0.4], [True, 1.0, 1.0], [0.0] * 6, [0.0] * 2)
    theta, flags = [0.0] * 6, [0.0] * 2
    puma_ik([1.0, 0, 0, 0, 0.5, 0.1, 0.4], [1.0, -1.0, 1.0], theta, flags)
    assert np.isfinite(theta).all()


def test_user_errors_are_user_errors() -> None:
    with pytest.raises(UserError):
        pipeline.check_config(BuildConfig(cases=0))


@pytest.mark.parametrize(
    "stem", ["spatialkernels", "spatialkernels_batch", "spatialkernels_scheduled"]
)
@pytest.mark.parametrize("language", ["c99", "c++17"])
def test_generated_sources_compile_as_c99_and_as_cpp(
    stem: str, language: str, tmp_path: Path
) -> None:
    """``restrict`` only through the header's macro: the sources build beside C++ code."""
    import shutil

    compiler = shutil.which("g++" if language == "c++17" else "cc")
    if compiler is None:  # pragma: no cover - CI has both
        pytest.skip(f"no compiler for {language}")
    c_dir = REPO / "generated" / "c"
    lang = ["-x", "c++"] if language == "c++17" else []
    flags = [f"-std={language}", "-Wall", "-Wextra", "-Wpedantic", "-Werror", "-c", *lang]
    done = subprocess.run([compiler, *flags, "-I", str(c_dir), str(c_dir / f"{stem}.c"),
                           "-o", str(tmp_path / "x.o")], capture_output=True, text=True,
                          check=False)  # fmt: skip
    assert done.returncode == 0, done.stderr


def test_a_later_process_reuses_the_verification_cache(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Numba's on-disk cache names the module a kernel was compiled in: a second
    process verifying the same files (after this one verified others first) finds
    it under the same name, instead of failing to import it."""
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    first = write_spec(tmp_path / "first.py", doc="First.")
    pipeline.build(BuildConfig(out=tmp_path / "a", spec=first, cases=50))
    spec = write_spec(tmp_path / "ops.py", doc="Reused.")
    pipeline.build(BuildConfig(out=tmp_path / "b", spec=spec, cases=50))
    env = dict(os.environ, XDG_CACHE_HOME=str(tmp_path / "cache"))
    done = subprocess.run([sys.executable, "-m", "spatialgen.cli", "build", "--spec", str(spec),
                           "--out", str(tmp_path / "c"), "--cases", "50"], env=env,
                          capture_output=True, text=True, check=False)  # fmt: skip
    assert done.returncode == 0, done.stderr
