"""The README's worked example of a user operation, run as written."""

from __future__ import annotations

import ctypes
import re
import subprocess
import sys
from pathlib import Path

import numpy as np

from spatialgen.toolchain import compile_shared

REPO = Path(__file__).resolve().parents[1]


def readme_example(which: int = 0) -> str:
    text = (REPO / "README.md").read_text()
    blocks = re.findall(r"<!-- example-spec.*?-->\n```python\n(.*?)```", text, re.S)
    assert len(blocks) > which, "the README lost an example-spec block"
    return blocks[which]


def spatialgen(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "spatialgen.cli", *args], cwd=cwd,
                          capture_output=True, text=True, check=False)  # fmt: skip


def test_readme_example_builds_verifies_and_runs(tmp_path: Path) -> None:
    (tmp_path / "my_ops.py").write_text(readme_example())
    done = spatialgen("build", "--spec", "my_ops.py", "--package", "myops", "--out",
                      "build/myops", cwd=tmp_path)  # fmt: skip
    assert done.returncode == 0, done.stderr
    says = "qv_to_frame: verified on 2000 random cases (200 in pure Python) in 18 functions"
    assert says in done.stdout, done.stdout
    assert "15 mul, 15 add" in done.stdout
    out = tmp_path / "build" / "myops"
    for rel in ("python/myops/python.py", "python/myops/numba.py", "c/myops.h", "c/myops.c",
                "ops.md"):  # fmt: skip
        assert (out / rel).is_file(), rel
    # The generated package imports from where the README says and computes the
    # point in T's frame: T rotates by 90 degrees about z and moves by (1, 0, 0).
    script = (
        "import math, numpy as np\n"
        "from myops.numba import qv_to_frame\n"
        "h = math.sqrt(0.5)\n"
        "out = np.empty(3)\n"
        "qv_to_frame(np.array([h, 0, 0, h, 1.0, 0, 0]), np.array([1.0, 1.0, 0]), out)\n"
        "print((out.round(12) + 0.0).tolist())\n"
    )
    run = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         env={"PYTHONPATH": str(out / "python")}, check=False)  # fmt: skip
    assert run.returncode == 0, run.stderr
    assert run.stdout.strip() == "[1.0, 0.0, 0.0]"


def test_readme_natural_rotation_reaches_the_papers_count(tmp_path: Path) -> None:
    """The README's second spec: a rotation written as two Hamilton products, with q
    declared unit, builds at Eq. (20)'s count and says what it cost as written."""
    (tmp_path / "rotate.py").write_text(readme_example(1))
    done = spatialgen("build", "--spec", "rotate.py", "--out", "out", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert "rotate  15 mul, 12 add" in done.stdout
    header = (tmp_path / "out" / "c" / "spatialkernels.h").read_text()
    assert "as written it costs 24 mul, 17 add" in header
    assert "Assumes q is a unit quaternion" in header
    bare = readme_example(1).replace('unit=("q",), ', "")
    (tmp_path / "rotate.py").write_text(bare)
    done = spatialgen("build", "--spec", "rotate.py", "--out", "out2", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert "rotate  19 mul, 19 add" in done.stdout  # q may be any quaternion: no Eq. (20)


def test_a_wrong_reference_fails_verification_and_writes_nothing(tmp_path: Path) -> None:
    spec = readme_example().replace('"nji,nj->ni"', '"nij,nj->ni"')  # R instead of R^T
    (tmp_path / "my_ops.py").write_text(spec)
    done = spatialgen("build", "--spec", "my_ops.py", "--out", "out", cwd=tmp_path)
    assert done.returncode == 1
    assert "verification failed: qv_to_frame" in done.stderr
    assert not (tmp_path / "out").exists()


def test_readme_c_example_compiles_and_runs(tmp_path: Path) -> None:
    """Every C snippet of the README compiles as written (C99, strict) and runs."""
    import shutil

    blocks = re.findall(r"```c\n(.*?)```", (REPO / "README.md").read_text(), re.S)
    assert blocks, "the README lost its C example"
    cc = shutil.which("cc") or shutil.which("gcc")
    assert cc is not None, "the tests need a C compiler"
    for i, block in enumerate(blocks):
        source = tmp_path / f"app{i}.c"
        source.write_text(block)
        exe = tmp_path / f"app{i}"
        flags = ["-std=c99", "-O2", "-Wall", "-Wextra", "-Wpedantic", "-Werror"]
        c_dir = REPO / "generated" / "c"
        done = subprocess.run([cc, *flags, "-I", str(c_dir), str(source),
                               str(c_dir / "spatialkernels.c"), "-o", str(exe), "-lm"],
                              capture_output=True, text=True, check=False)  # fmt: skip
        assert done.returncode == 0, done.stderr
        run = subprocess.run([str(exe)], capture_output=True, text=True, check=False)
        assert run.returncode == 0, run.stderr
        assert [float(x) for x in run.stdout.split()] == [1.5403, 2.84147, 3.0]  # %g, 6 digits


def test_readme_python_examples_run() -> None:
    """Every Python block of the README runs as written (the spec example only
    defines its operation; the build of it is tested above)."""
    blocks = re.findall(r"```python\n(.*?)```", (REPO / "README.md").read_text(), re.S)
    assert len(blocks) >= 3, "the README lost its Python examples"
    assert "from_matrix" in blocks[0], "the first example starts from a 4x4 matrix"
    for block in blocks:
        exec(compile(block, "README.md", "exec"), {"__name__": "readme_example"})  # noqa: S102


MANY = '''
import inspect

from spatialgen.spec import Vec3, operation

N = 33


def body(*xs):
    total = xs[0]
    for x in xs[1:]:
        total = total + x
    return total


body.__signature__ = inspect.Signature(
    [inspect.Parameter(f"v{i}", inspect.Parameter.POSITIONAL_OR_KEYWORD) for i in range(N)])
body.__annotations__ = {**{f"v{i}": Vec3 for i in range(N)}, "return": Vec3}
body.__name__ = "sum33"
sum33 = operation(reference=lambda *xs: sum(xs))(body)
'''


def test_an_operation_of_over_30_operands_builds(tmp_path: Path) -> None:
    """34 operands: CPython passes them to the element call as one tuple (which Numba
    could not inline at its own IR level; LLVM inlines it); the build still writes
    and verifies every form."""
    (tmp_path / "many.py").write_text(MANY)
    done = spatialgen("build", "--spec", "many.py", "--out", "out", "--cases", "50",
                      cwd=tmp_path)  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "sum33: verified on 50 random cases in 18 functions" in done.stdout
    # a broadcast specialization per input would be 33 copies of the body per precision
    batch = (tmp_path / "out" / "c" / "spatialkernels_batch.c").read_text()
    helpers = re.findall(r"static void spatialkernels_sum33_batch(_f32)?_(v\d+)_once\(", batch)
    assert sorted(helpers) == sorted((p, f"v{i}") for p in ("", "_f32") for i in range(4))
    # an input without one (v4), and one with (v0), broadcast: the general loop's sums
    sources = sorted((tmp_path / "out" / "c").glob("*.c"))
    lib = ctypes.CDLL(str(compile_shared(sources, tmp_path, "many", ("-O1", "-shared", "-fPIC"))))
    fn = lib.spatialkernels_sum33_batch
    rng = np.random.default_rng(1)
    xs = [rng.standard_normal((5, 3)) for _ in range(33)]
    for broadcast in (0, 4):
        out = np.zeros((5, 3))
        args: list[object] = [ctypes.c_ssize_t(5)]
        for i, x in enumerate(xs):
            stride = 0 if i == broadcast else 3
            args += [x.ctypes.data_as(ctypes.c_void_p), ctypes.c_ssize_t(stride)]
        fn(*args, out.ctypes.data_as(ctypes.c_void_p), ctypes.c_ssize_t(3))
        want = sum(x if i != broadcast else np.tile(x[0], (5, 1)) for i, x in enumerate(xs))
        np.testing.assert_allclose(out, want, rtol=1e-12, atol=1e-12)
