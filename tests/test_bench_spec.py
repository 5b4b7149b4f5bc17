"""`spatialgen bench --spec`: a user's operations built, verified and timed, and
what a bad spec gets."""

from __future__ import annotations

import tempfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from spatialgen.bench import command
from spatialgen.bench.harness import Harness
from spatialgen.bench.subject import Subject, from_spec
from spatialgen.samples import sample_inputs

# A point in T's frame, R^T (v - p), for a QV and an HT under the names of catalogue
# kernels: the bench must time the spec's kernels, not the catalogue's (R v + p),
# and compare the two as a pair of the spec's.
SPEC = '''
import numpy as np

from spatialgen.spec import HT, QV, Vec3, operation


def to_frame(T, v):
    s, x, y, z = T[:, 0], T[:, 1], T[:, 2], T[:, 3]
    R = np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - s * z), 2 * (x * z + s * y)], -1),
        np.stack([2 * (x * y + s * z), 1 - 2 * (x * x + z * z), 2 * (y * z - s * x)], -1),
        np.stack([2 * (x * z - s * y), 2 * (y * z + s * x), 1 - 2 * (x * x + y * y)], -1),
    ], 1)
    if len(v) == REFUSED:
        raise RuntimeError("this reference refuses that many points")
    return np.einsum("nji,nj->ni", R, v - T[:, 4:7])


@operation(reference=to_frame)
def qv_apply(T: QV, v: Vec3) -> Vec3:
    """R^T (v - p)."""
    return T.q.conj().rotate(v - T.p)


def ht_to_frame(T, v):
    o, a, d = T[:, 0:3], T[:, 3:6], v - T[:, 6:9]
    return np.stack([(np.cross(o, a) * d).sum(1), (o * d).sum(1), (a * d).sum(1)], 1)


@operation(reference=ht_to_frame)
def ht_apply(T: HT, v: Vec3) -> Vec3:
    """R^T (v - p)."""
    return T.R.T * (v - T.p)
'''


def _spec(folder: Path, refused: int = -1) -> Path:
    path = folder / "frames.py"
    path.write_text(SPEC.replace("REFUSED", str(refused)))
    return path


def _to_frame(T: np.ndarray, v: np.ndarray) -> np.ndarray:
    """R^T (v - p) by scipy-free quaternion algebra: q* (v - p) q, row by row."""
    out = np.empty_like(v)
    for i, (t, w) in enumerate(zip(T, v, strict=True)):
        s, u = t[0], -t[1:4]  # the conjugate's vector part
        d = w - t[4:7]
        out[i] = d + 2 * s * np.cross(u, d) + 2 * np.cross(u, np.cross(u, d))
    return out


@pytest.fixture(scope="module")
def subject(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Subject]:
    with from_spec(_spec(tmp_path_factory.mktemp("spec"))) as built:
        yield built


def test_the_specs_kernels_are_the_ones_timed(subject: Subject) -> None:
    """The C the harness links and the Numba module are the spec's: they compute
    the point in T's frame, not the catalogue's qv_apply."""
    assert not subject.catalogue
    assert {k: c.summary() for k, c in subject.counts.items()} == {
        "qv_apply": "15 mul, 15 add", "ht_apply": "15 mul, 12 add"}  # n = o x a, d = v - p, 3 dots
    op = next(op for op in subject.ops if op.name == "qv_apply")
    inputs = sample_inputs(op, 37)
    T, v = inputs["T"], inputs["v"]
    want = _to_frame(T, v)
    out = np.empty_like(v)
    Harness(eigen=False, spec_c=(subject.c_dir, subject.package)).call(
        subject.symbol(op, "batch"), 37, [T, v, out], 2)
    np.testing.assert_allclose(out, want, atol=1e-12)
    np.testing.assert_allclose(subject.batch.qv_apply(T, v), want, atol=1e-12)
    np.testing.assert_allclose(subject.batch.qv_apply_soa(T.T.copy(), v.T.copy()).T, want,
                               atol=1e-12)  # fmt: skip


def _temporary_builds() -> set[Path]:
    return set(Path(tempfile.gettempdir()).glob("spatialgen-bench-spec-*"))


def test_bench_of_a_spec_writes_its_report(tmp_path: Path) -> None:
    spec = _spec(tmp_path)
    runs = tmp_path / "runs"  # a spec is the user's code: the bench runs it once
    spec.write_text(spec.read_text() + f"\nopen({str(runs)!r}, 'a').write('ran\\n')\n")
    before = _temporary_builds()
    out = tmp_path / "bench"
    assert command.main(["--spec", str(spec), "--n", "32", "--repeats", "1",
                         "--sample-seconds", "0.0001", "--out", str(out)]) == 0  # fmt: skip
    text = (out / "bench.md").read_text()
    assert f"the operations of `{spec}`" in text
    row = next(line for line in text.splitlines() if line.startswith("| `qv_apply` | 15 mul"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[6:8] == ["-", "-"], row  # no hand C or Eigen for a spec's kernel
    assert "`qv_apply` numpy: reference" in text
    # the catalogue's tables are not the spec's; its own pair is compared
    assert "beside the predicted ones" not in text and "T broadcast" not in text
    pair = next(line for line in text.splitlines() if line.startswith("| `ht_apply` / `qv_"))
    cells = [c.strip() for c in pair.strip("|").split("|")]
    assert cells[1:4] == ["15 mul, 12 add", "15 mul, 15 add", f"{27 / 30:.2f}"], pair
    # the port model's prediction (llvm-mca's where installed), and every time ratio
    assert all(float(c) > 0 for c in cells[5:]), pair
    assert cells[4] == "-" or float(cells[4]) > 0, pair
    assert _temporary_builds() <= before  # the build's folder is gone
    assert runs.read_text() == "ran\n"


def test_a_reference_that_fails_when_timed_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:  # fmt: skip
    spec = _spec(tmp_path, refused=41)
    status = command.main(["--spec", str(spec), "--n", "41", "--repeats", "1",
                           "--sample-seconds", "0.0001", "--out", str(tmp_path / "b")])  # fmt: skip
    err = capsys.readouterr().err
    assert status == 2 and err.count("\n") == 1, err
    assert "the reference of 'qv_apply' raised RuntimeError at N = 41" in err
    assert not (tmp_path / "b" / "bench.md").exists()


def test_a_spec_that_fails_verification_is_exit_1(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:  # fmt: skip
    spec = tmp_path / "wrong.py"
    spec.write_text(SPEC.replace("REFUSED", "-1").replace("v - T.p", "v + T.p"))
    assert command.main(["--spec", str(spec), "--n", "8", "--out", str(tmp_path / "b")]) == 1
    err = capsys.readouterr().err
    assert err.startswith("spatialgen bench: verification failed: qv_apply") and err.count(
        "\n") == 1, err
    assert not (tmp_path / "b").exists()


@pytest.mark.parametrize(("args", "message"), [
    (["--spec", "{dir}/none.py"], "spec file {dir}/none.py does not exist"),
    (["--spec", "{spec}", "--ops", "ht_compose"], "unknown operation ht_compose in {spec}"),
    (["--spec", "{spec}", "--c-dir", "{dir}"], "--c-dir times a catalogue build's C"),
    (["--ops", ","], "--ops names no kernel"),
])  # fmt: skip
def test_bad_spec_arguments_are_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], args: list[str], message: str
) -> None:  # fmt: skip
    spec = _spec(tmp_path)
    argv = [a.format(dir=tmp_path, spec=spec) for a in args]
    assert command.main([*argv, "--out", str(tmp_path / "b")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message.format(dir=tmp_path, spec=spec) in err, err
    assert not (tmp_path / "b").exists()


# Five operands (a Scalar among them, two outputs), and one of nine, more than the
# harness's C calls.
WIDE = '''
import numpy as np

from spatialgen.spec import Quat4, Scalar, Vec3, operation


def _scaled(q, v, t):
    u, s = q[:, 1:4], q[:, :1]
    c = np.cross(u, v)
    return (v + 2.0 * (s * c + np.cross(u, c))) * t, 2.0 * t


@operation(unit=("q",), reference=_scaled, outputs={"rv": Vec3, "twice": Scalar})
def scaled_rotate(q: Quat4, v: Vec3, t: Scalar):
    """q v q* scaled by t, and 2 t."""
    return q.rotate(v) * t, 2 * t


@operation(reference=lambda a, b, c, d, e, f, g, h: a + b + c + d + e + f + g + h)
def sum8(a: Vec3, b: Vec3, c: Vec3, d: Vec3, e: Vec3, f: Vec3, g: Vec3, h: Vec3) -> Vec3:
    """The sum of eight vectors."""
    return a + b + c + d + e + f + g + h
'''


def test_a_kernel_of_five_operands_is_timed_in_every_form(tmp_path: Path) -> None:
    spec = tmp_path / "wide.py"
    spec.write_text(WIDE)
    out = tmp_path / "bench"
    assert command.main(["--spec", str(spec), "--ops", "scaled_rotate", "--n", "16",
                         "--repeats", "1", "--sample-seconds", "0.0001", "--out", str(out)]) == 0
    forms = (out / "bench.md").read_text().split("### Batched forms")[1]
    row = next(line for line in forms.splitlines() if line.startswith("| `scaled_rotate` |"))
    assert "| - |" not in row, row  # C and Numba, _batch and _soa, float64 and float32


def test_a_kernel_of_more_operands_than_the_harness_calls_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:  # fmt: skip
    spec = tmp_path / "wide.py"
    spec.write_text(WIDE)
    assert command.main(["--spec", str(spec), "--ops", "sum8", "--n", "16",
                         "--out", str(tmp_path / "b")]) == 2  # fmt: skip
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "sum8 has 9 operands; the bench times kernels of at most 8" \
        in err, err
