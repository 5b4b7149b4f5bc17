"""The wheel carries the compiled batch C: built from this checkout, unpacked, and
imported with no C compiler reachable, ``spatialgen.cbatch.load()`` loads the
library in the package and writes nothing."""

from __future__ import annotations

import os
import platform
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

CHECK = """
import numpy as np
from spatialgen import cbatch
lib = cbatch.load()
assert lib.source == str(cbatch.installed_library()), lib.source
T = np.array([np.cos(0.5), 0.0, 0.0, np.sin(0.5), 1.0, 2.0, 3.0])
got = lib.qv_apply(T, np.array([[1.0, 0.0, 0.0]]))
assert np.allclose(got, [[1 + np.cos(1.0), 2 + np.sin(1.0), 3.0]]), got
assert lib.qv_apply_f32(T.astype(np.float32), np.ones((4, 3), np.float32)).dtype == np.float32
"""


# Both libraries of the wheel on every kernel, float64 and float32: the same bits
# (the AVX2 one is compiled with contraction off), and float64 within the build's
# tolerance of each kernel's independent reference (the Puma's are properties, and
# checked by the build).
SAME = """
import ctypes
import numpy as np
from spatialgen import cbatch, pipeline
from spatialgen.samples import sample_inputs
from spatialgen.verify import call_reference, relative_error
ops = pipeline.default_operations()
refs = pipeline.references_of(list(ops.values()))
libs = [cbatch.BatchLibrary(ctypes.CDLL(str(cbatch._extension(stem))), ops.values(), stem,
                            "spatialkernels_") for stem in ("_cbatch", "_cbatch_avx2")]
for name, op in ops.items():
    for dtype, suffix in ((np.float64, ""), (np.float32, "_f32")):
        inputs = sample_inputs(op, 257, seed=3, dtype=dtype)
        args = [inputs[p.name] for p in op.inputs]
        portable, avx2 = (lib.kernels[name + suffix](*args) for lib in libs)
        for a, b in zip(*(x if isinstance(x, tuple) else (x,) for x in (portable, avx2))):
            assert np.array_equal(a, b, equal_nan=True), (name + suffix, abs(a - b).max())
        if dtype == np.float64 and callable(refs[name]):
            want = call_reference(op, refs[name], inputs)
            got = portable if isinstance(portable, tuple) else (portable,)
            for p, g in zip(op.outputs, got):
                assert relative_error(g, want[p.name]) <= 1e-12, (name, p.name)
print(len(ops))
"""


def _cpu_flags() -> set[str]:
    """The CPU's feature flags, as Linux reports them (empty elsewhere)."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return set()
    return next((set(line.split(":", 1)[1].split()) for line in text.splitlines()
                 if line.startswith("flags")), set())  # fmt: skip


@pytest.fixture(scope="module")
def site(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The wheel of this checkout, unpacked."""
    tmp = tmp_path_factory.mktemp("wheel")
    done = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(tmp), str(REPO)],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    (wheel,) = tmp.glob("spatialgen-*.whl")
    with zipfile.ZipFile(wheel) as z:
        z.extractall(tmp / "site")
    return tmp / "site"


def _python(site: Path, script: str, cwd: Path, **env: str) -> subprocess.CompletedProcess[str]:
    """``script`` run on the unpacked wheel, with no C compiler reachable."""
    env = {**os.environ, "PYTHONPATH": str(site), "PATH": str(cwd), "CC": "no-compiler",
           "TMPDIR": str(cwd), **env}  # fmt: skip
    return subprocess.run([sys.executable, "-c", script], cwd=cwd, env=env,
                          capture_output=True, text=True, check=False)  # fmt: skip


def test_the_wheel_loads_its_c_without_a_compiler(site: Path, tmp_path: Path) -> None:
    assert list((site / "spatialkernels").glob("_cbatch.*.so"))
    done = _python(site, CHECK, tmp_path)
    assert done.returncode == 0, done.stderr
    assert list(tmp_path.iterdir()) == []


@pytest.mark.skipif(platform.machine().lower() not in ("x86_64", "amd64"),
                    reason="the AVX2 library is built on x86-64 only")  # fmt: skip
def test_the_wheel_runs_its_avx2_library_where_the_cpu_has_it(site: Path, tmp_path: Path) -> None:
    assert list((site / "spatialkernels").glob("_cbatch_avx2.*.so"))
    which = "from spatialgen import cbatch; print(cbatch.installed_library().name)"
    done = _python(site, which, tmp_path)
    assert done.returncode == 0, done.stderr
    has = {"avx2", "fma"} <= _cpu_flags()
    assert done.stdout.startswith("_cbatch_avx2." if has else "_cbatch."), done.stdout
    done = _python(site, which, tmp_path, SPATIALKERNELS_PORTABLE="1")
    assert done.returncode == 0 and done.stdout.startswith("_cbatch."), done.stdout
    if has:
        done = _python(site, SAME, tmp_path)
        assert done.returncode == 0, done.stderr
        assert int(done.stdout) > 30  # every kernel of the catalogue was compared
