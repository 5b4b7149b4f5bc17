"""The wheel carries the compiled batch C: built from this checkout, unpacked, and
imported with no C compiler reachable, ``spatialgen.cbatch.load()`` loads the
library in the package and writes nothing."""

from __future__ import annotations

import os
import subprocess
import sys
import zipfile
from pathlib import Path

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


def test_the_wheel_loads_its_c_without_a_compiler(tmp_path: Path) -> None:
    done = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(tmp_path), str(REPO)],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    (wheel,) = tmp_path.glob("spatialgen-*.whl")
    site = tmp_path / "site"
    with zipfile.ZipFile(wheel) as z:
        z.extractall(site)
    assert list((site / "spatialkernels").glob("_cbatch*.so"))
    empty = tmp_path / "empty"
    empty.mkdir()
    env = {**os.environ, "PYTHONPATH": str(site), "PATH": str(empty), "CC": "no-compiler",
           "TMPDIR": str(empty)}  # fmt: skip
    done = subprocess.run([sys.executable, "-c", CHECK], cwd=empty, env=env,
                          capture_output=True, text=True, check=False)  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert list(empty.iterdir()) == []
