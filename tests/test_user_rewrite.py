"""A user's own operation gets the rewrite stage (issue 11, item 1): what it assumes of
its inputs is declared (``@operation(unit=...)``, the layouts' defaults otherwise),
the stage uses exactly that, and every form's documentation says so.

(a) The declaration: defaults (HT and QV rigid, nothing else), ``unit=()``, and clear
    errors for a name that is not an input, a layout with no unit form, a string, a
    repeat, and a normalizer that assumes its own input unit.
(b) ``search``: a rotation written from the definition reaches the paper's 15 mul,
    12 add when ``q`` is declared unit, and without the declaration the kernel
    still agrees with an independent reference off the unit sphere (nothing assumed
    that was not declared); ``search=False`` keeps the program as written.
(c) A build of a user's spec file: the header and docstrings state the counts, the
    count as written and the assumption; every form is verified (exit 0).
"""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import sympy as sp

from spatialgen.algebra import Quat
from spatialgen.cost import PAPER
from spatialgen.evaluate import evaluate
from spatialgen.rewrite import compile_paper, search
from spatialgen.spec import HT, QV, Quat4, Scalar, SpecError, Vec3, operation

REPO = Path(__file__).resolve().parents[1]


def rotate_reference(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``q (0, v) q*`` for any quaternion: |q|^2 R(q / |q|) v, R by its matrix."""
    s, x, y, z = (q / np.linalg.norm(q, axis=1, keepdims=True)).T
    R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - s * z), 2 * (x * z + s * y)],
                  [2 * (x * y + s * z), 1 - 2 * (x * x + z * z), 2 * (y * z - s * x)],
                  [2 * (x * z - s * y), 2 * (y * z + s * x), 1 - 2 * (x * x + y * y)]])  # fmt: skip
    return np.einsum("ijn,nj->ni", R, v) * np.sum(q * q, axis=1, keepdims=True)


def sandwich(q: Quat4, v: Vec3) -> Vec3:
    """Rotation as a user writes it: two Hamilton products."""
    return (q * Quat(0, v) * q.conj()).v


def declared(**kwargs: object) -> object:
    return operation(**kwargs)(sandwich)  # type: ignore[arg-type]


# ---- (a) the declaration ---------------------------------------------------------------------


def test_the_layouts_defaults_assume_the_rigid_transforms_rigid() -> None:
    @operation()
    def f(T: HT, A: QV, q: Quat4, v: Vec3) -> Vec3:
        return v

    assert f.unit == ("T", "A")
    assert "T's o and a are orthonormal" in f.documentation()
    assert "A.q is a unit quaternion" in f.documentation()
    assert "q is a unit quaternion (s^2" not in f.documentation()  # Quat4: not assumed

    @operation(unit=())
    def g(T: HT, A: QV) -> Vec3:
        return T.p

    assert g.unit == () and "Assumes" not in g.documentation()


@pytest.mark.parametrize(
    ("unit", "message"),
    [
        (("w",), "'w', which is not an input"),
        (("v", "v"), "repeats a name"),
        ("q", "takes a sequence of input names"),
    ],
)
def test_a_bad_declaration_is_a_clear_error(unit: object, message: str) -> None:
    with pytest.raises(SpecError, match=message):
        declared(unit=unit)


def test_a_layout_with_no_unit_form_is_refused() -> None:
    with pytest.raises(SpecError, match="has no unit form"):

        @operation(unit=("t",))
        def f(t: Scalar) -> Scalar:
            return t


def test_a_normalizer_that_assumes_its_input_unit_is_refused() -> None:
    @operation()  # the QV default: T rigid, yet the body normalizes T.q
    def renormalize(T: QV) -> QV:
        n = 1 / sp.sqrt(T.q.s**2 + T.q.v.dot(T.q.v))
        return [T.q.s * n, *(T.q.v * n), *T.p]

    with pytest.raises(SpecError, match=r"divides by the norm of input 'T'.*unit=\(\)"):
        search(renormalize)
    fixed = operation(unit=())(renormalize.body)
    assert search(fixed) is not None


# ---- (b) the stage on a user's operation -----------------------------------------------------


def counts(op: object) -> tuple[int, int]:
    c = PAPER.count(compile_paper(op))  # type: ignore[arg-type]
    return c.mul, c.add


def test_a_declared_unit_quaternion_reaches_the_paper() -> None:
    op = declared(unit=("q",))
    assert counts(op) == (24, 17)  # as written
    found = search(op)  # type: ignore[arg-type]
    assert counts(found) == (15, 12)
    assert "as written it costs 24 mul, 17 add" in found.doc
    assert "q is a unit quaternion" in found.documentation()
    rng = np.random.default_rng(5)
    q = rng.normal(size=(64, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    v = rng.normal(size=(64, 3))
    got = evaluate(compile_paper(found), {"q": q, "v": v})["out"]
    np.testing.assert_allclose(got, rotate_reference(q, v), rtol=0, atol=1e-13)


def test_without_the_declaration_nothing_is_assumed() -> None:
    found = search(declared())  # type: ignore[arg-type]
    assert counts(found) != (15, 12)
    rng = np.random.default_rng(6)
    q = rng.normal(size=(64, 4)) * rng.uniform(0.3, 3.0, size=(64, 1))  # not unit
    v = rng.normal(size=(64, 3))
    got = evaluate(compile_paper(found), {"q": q, "v": v})["out"]
    want = rotate_reference(q, v)
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12 * np.abs(want).max())


def test_search_off_keeps_the_program_as_written() -> None:
    op = declared(unit=("q",), search=False)
    assert search(op) is op  # type: ignore[arg-type]


# ---- (c) a build ------------------------------------------------------------------------------

SPEC = '''
import numpy as np

from spatialgen.algebra import Quat
from spatialgen.spec import QV, Quat4, Vec3, operation


def _rotate(q, v):
    s, x, y, z = (q / np.linalg.norm(q, axis=1, keepdims=True)).T
    R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - s * z), 2 * (x * z + s * y)],
                  [2 * (x * y + s * z), 1 - 2 * (x * x + z * z), 2 * (y * z - s * x)],
                  [2 * (x * z - s * y), 2 * (y * z + s * x), 1 - 2 * (x * x + y * y)]])
    return np.einsum("ijn,nj->ni", R, v)


@operation(unit=("q",), reference=_rotate)
def my_rotate(q: Quat4, v: Vec3) -> Vec3:
    """Rotate v by q, from the definition."""
    return (q * Quat(0, v) * q.conj()).v


@operation(reference=lambda T, v: _rotate(T[:, :4], v) + T[:, 4:])
def my_apply(T: QV, v: Vec3) -> Vec3:
    """Apply a QV to a point, from the definition."""
    return (T.q * Quat(0, v) * T.q.conj()).v + T.p
'''


def test_a_users_spec_builds_at_the_papers_counts(tmp_path: Path) -> None:
    spec = tmp_path / "mine.py"
    spec.write_text(textwrap.dedent(SPEC))
    out = tmp_path / "out"
    command = [sys.executable, "-m", "spatialgen.cli", "build", "--spec", str(spec),
               "--out", str(out)]  # fmt: skip
    run = subprocess.run(command, cwd=tmp_path, capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    assert "my_rotate  15 mul, 12 add" in run.stdout
    assert "my_apply   15 mul, 15 add" in run.stdout
    header = (out / "c" / "spatialkernels.h").read_text()
    assert "as written it costs 24 mul, 17 add" in header
    assert "Assumes q is a unit quaternion" in header
    assert "Assumes T.q is a unit quaternion" in header
    python = (out / "python" / "spatialkernels" / "numba.py").read_text()
    assert python.count("Assumes") == 2
