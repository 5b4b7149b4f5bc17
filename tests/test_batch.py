"""The batched kernels: the C ``<kernel>_batch`` functions through
:mod:`spatialgen.cbatch` and the Numba gufuncs of ``spatialkernels.batch``, in
float64 and float32, against the numpy references (or, for a kernel without
one, the scalar kernel); broadcasting, ``out=``, strided operands, bad input;
the OpenMP and parallel variants; the C toolchain and the temporary folders of
:func:`spatialgen.cbatch.load`; and smoke runs of the benchmark, from the
checkout and from a plain install.
"""

from __future__ import annotations

import ctypes
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

from spatialgen import bench, cbatch, toolchain
from spatialgen.bench.charts import chart_svg
from spatialgen.bench.subject import catalogue
from spatialgen.errors import UserError
from spatialgen.pipeline import default_operations
from spatialgen.samples import sample_inputs
from spatialgen.verify import relative_error, run_kernel

REPO = Path(__file__).resolve().parents[1]
GENERATED = REPO / "generated"
OPS = default_operations()
NAMES = list(OPS)
CASES = 300
TOL = {np.float64: 1e-12, np.float32: 2e-5}
# An inverse kinematics solution in float32 loses more than a few ulps where the
# arm is near a singularity; there the float32 form is checked more loosely.
TOL32_LOOSE = {"puma_ik": 5e-2}

try:
    from spatialgen.references import REFERENCES
except ImportError:  # pragma: no cover - the references are another module's
    REFERENCES = {}


@pytest.fixture(scope="module")
def clib() -> cbatch.BatchLibrary:
    return cbatch.load()


@pytest.fixture(scope="module")
def nb():  # noqa: ANN201 - the generated module
    import spatialkernels.batch

    return spatialkernels.batch


def _inputs(name: str, n: int = CASES, dtype: type = np.float64) -> dict[str, np.ndarray]:
    inputs = sample_inputs(OPS[name], n, seed=len(name) + n)
    if "k" in inputs:  # the axis of *_from_axis_angle must be a unit vector
        inputs["k"] /= np.linalg.norm(inputs["k"], axis=1, keepdims=True)
    return {k: v.astype(dtype) for k, v in inputs.items()}


def _want(name: str, inputs: dict[str, np.ndarray]) -> list[np.ndarray]:
    """Each output's expected values, in float64."""
    op = OPS[name]
    ins = [inputs[p.name].astype(np.float64) for p in op.inputs]
    if name in REFERENCES and len(op.outputs) == 1:
        return [REFERENCES[name](*ins)]
    import spatialkernels.numba as scalar

    named = dict(zip([p.name for p in op.inputs], ins, strict=True))
    got = run_kernel(getattr(scalar, name), op, named)
    return [got[p.name] for p in op.outputs]


def _call(impl: str, clib: cbatch.BatchLibrary, nb, name: str, *args, **kwargs):  # noqa: ANN001, ANN202
    if impl == "c":
        return getattr(clib, name)(*args, **kwargs)
    return getattr(nb, name)(*args, **kwargs)


def _as_list(x: object) -> list[np.ndarray]:
    return list(x) if isinstance(x, tuple) else [x]  # type: ignore[list-item]


@pytest.mark.parametrize("dtype", [np.float64, np.float32], ids=["f64", "f32"])
@pytest.mark.parametrize("impl", ["c", "numba"])
@pytest.mark.parametrize("name", NAMES)
def test_batch_matches_reference(name: str, impl: str, dtype: type, clib, nb) -> None:  # noqa: ANN001
    suffix = "_f32" if dtype == np.float32 else ""
    inputs = _inputs(name, dtype=dtype)
    want = _want(name, inputs)
    op = OPS[name]
    got = _as_list(_call(impl, clib, nb, name + suffix, *[inputs[p.name] for p in op.inputs]))
    tol = TOL[dtype] if dtype == np.float64 else TOL32_LOOSE.get(name, TOL[dtype])
    for g, w, port in zip(got, want, op.outputs, strict=True):
        assert g.dtype == dtype and g.shape == (CASES, port.layout.size)
        if name.startswith("qv_from") or name == "puma_ik":
            # q and -q, and an IK branch: compare with the scalar float64 kernel
            w = _want_scalar(name, inputs)[op.outputs.index(port)]
        err = relative_error(g.astype(np.float64), w)
        assert err <= tol, f"{name}{suffix} ({impl}) {port.name}: relative error {err:.3g}"


def _want_scalar(name: str, inputs: dict[str, np.ndarray]) -> list[np.ndarray]:
    import spatialkernels.numba as scalar

    op = OPS[name]
    ins = {k: v.astype(np.float64) for k, v in inputs.items()}
    got = run_kernel(getattr(scalar, name), op, ins)
    return [got[p.name] for p in op.outputs]


@pytest.mark.parametrize("impl", ["c", "numba"])
def test_float64_batch_is_the_scalar_kernel_bit_for_bit(impl: str, clib, nb) -> None:  # noqa: ANN001
    """The batch wraps the scalar body: same operations, same rounding."""
    for name in ("ht_compose", "qv_compose_normalized", "qv_from_ht", "ht_inverse_normalized"):
        inputs = _inputs(name, 50)
        got = _call(impl, clib, nb, name, *inputs.values())
        assert np.array_equal(got, _want_scalar(name, inputs)[0]), (name, impl)


def _c_functions(source: str) -> dict[str, list[str]]:
    found = re.findall(r"^void (\w+)\([^)]*\)\n\{\n(.*?)\n\}$", source, re.M | re.S)
    return {name: [line.strip() for line in body.splitlines()] for name, body in found}


def test_c_batch_body_is_the_counted_scalar_body() -> None:
    """Each C batch loop holds exactly the scalar kernel's statements (so the
    counts of the report hold per element), after one pointer per operand."""
    funcs = _c_functions((GENERATED / "c" / "spatialkernels.c").read_text())
    funcs.update(_c_functions((GENERATED / "c" / "spatialkernels_batch.c").read_text()))
    for name, op in OPS.items():
        scalar = funcs[f"spatialkernels_{name}"]
        batch = funcs[f"spatialkernels_{name}_batch"]
        nports = len(op.inputs) + len(op.outputs)
        start = next(i for i, line in enumerate(batch) if line.startswith("for ("))
        body = batch[start + 1 + nports : -1]
        assert body == scalar, name
        f32 = [re.sub(r"\bfloat\b", "double", s) for s in funcs[f"spatialkernels_{name}_f32"]]
        assert len(f32) == len(scalar), name
        assert [s.split(" = ")[0] for s in f32] == [s.split(" = ")[0] for s in scalar], name


def test_header_compiles_as_cpp_and_c_with_strict_flags(tmp_path: Path) -> None:
    cxx = shutil.which("g++") or shutil.which("c++")
    if cxx is None:
        pytest.skip("no C++ compiler")
    for header in ("spatialkernels.h", "spatialkernels_batch.h"):
        done = subprocess.run(
            [cxx, "-Wall", "-Wextra", "-Wpedantic", "-Werror", "-fsyntax-only", "-x", "c++",
             str(GENERATED / "c" / header)],
            capture_output=True, text=True, check=False,
        )  # fmt: skip
        assert done.returncode == 0, done.stderr
    # the strict -O2 build of the verifier, besides the -O3 -march=native one of clib
    cbatch.compile_library(tmp_path, flags=(*cbatch.FLAGS[:1], "-O2", *cbatch.FLAGS[3:]))


# ---- broadcasting, out=, strides ----------------------------------------------------------------


@pytest.mark.parametrize("impl", ["c", "numba"])
@pytest.mark.parametrize("dtype", [np.float64, np.float32], ids=["f64", "f32"])
def test_one_transform_against_n_points(impl: str, dtype: type, clib, nb) -> None:  # noqa: ANN001
    suffix = "_f32" if dtype == np.float32 else ""
    for name, port in (("ht_apply", "T"), ("qv_apply", "T"), ("qv_compose", "A")):
        x = _inputs(name, 40, dtype)
        other = next(k for k in x if k != port)
        one = x[port][3]
        tiled = np.ascontiguousarray(np.broadcast_to(one, x[port].shape))
        full = _call(
            impl,
            clib,
            nb,
            name + suffix,
            *((tiled, x[other]) if port != "v" else (x[other], tiled)),
        )
        if impl == "c" and name == "qv_apply":
            # one QV for many points: converted to an HT once, then ht_apply's loop
            hts = _call(impl, clib, nb, "ht_from_qv" + suffix, one[None, :])
            routed = _call(impl, clib, nb, "ht_apply" + suffix, hts, x[other])
            assert relative_error(routed, full.astype(np.float64)) <= TOL[dtype]
            full = routed
        for single in (one, one[None, :]):
            got = _call(impl, clib, nb, name + suffix, single, x[other])
            assert np.array_equal(got, full), (name, impl, single.shape)
    # and N points against one point
    x = _inputs("ht_apply", 40, dtype)
    got = _call(impl, clib, nb, "ht_apply" + suffix, x["T"], x["v"][0])
    want = _call(impl, clib, nb, "ht_apply" + suffix, x["T"], np.tile(x["v"][0], (40, 1)))
    assert np.array_equal(got, want)
    # a single element in, a single element out
    got = _call(impl, clib, nb, "ht_apply" + suffix, x["T"][0], x["v"][0])
    assert got.shape == (3,) and np.array_equal(got, want[0])


@pytest.mark.parametrize("impl", ["c", "numba"])
def test_out_and_strided_operands(impl: str, clib, nb) -> None:  # noqa: ANN001
    x = _inputs("ht_compose", 30)
    want = _call(impl, clib, nb, "ht_compose", x["T"], x["U"])
    wide = np.zeros((30, 20))
    wide[:, 2:11] = x["T"]  # rows strided by 20 values
    out = np.full((30, 9), np.nan)
    got = _call(impl, clib, nb, "ht_compose", wide[:, 2:11], x["U"], out=out)
    assert got is out and np.array_equal(out, want)
    wide_out = np.zeros((30, 12))
    _call(impl, clib, nb, "ht_compose", x["T"], x["U"], out=wide_out[:, 1:10])
    assert np.array_equal(wide_out[:, 1:10], want) and not wide_out[:, [0, 10, 11]].any()
    reversed_rows = _call(impl, clib, nb, "ht_compose", x["T"][::-1], x["U"][::-1])
    assert np.array_equal(reversed_rows, want[::-1])
    empty = _call(impl, clib, nb, "ht_compose", x["T"][:0], x["U"][:0])
    assert empty.shape == (0, 9)


@pytest.mark.parametrize("impl", ["c", "numba"])
def test_multiple_outputs_and_shape_templates(impl: str, clib, nb) -> None:  # noqa: ANN001
    """ht_from_qv (QV in, HT out) and puma_ik (two outputs): allocated or given."""
    x = _inputs("ht_from_qv", 10)
    out = np.empty((10, 9))
    assert _call(impl, clib, nb, "ht_from_qv", x["T"], out=out) is out
    assert np.array_equal(out, _want_scalar("ht_from_qv", x)[0])
    if "puma_ik" in OPS:
        x = _inputs("puma_ik", 10)
        theta, flags = np.empty((10, 6)), np.empty((10, 2))
        got = _call(impl, clib, nb, "puma_ik", *x.values(), out=(theta, flags))
        assert got[0] is theta and got[1] is flags
        want = _want_scalar("puma_ik", x)
        assert np.array_equal(theta, want[0]) and np.array_equal(flags, want[1])


# ---- bad input ----------------------------------------------------------------------------------


def test_c_wrappers_reject_bad_arrays_naming_the_layout(clib) -> None:  # noqa: ANN001
    T, v = _inputs("ht_apply", 8).values()
    out = np.empty((8, 3))
    cases = [
        ((T[:, :7], v), {}, ValueError, "HT"),
        ((T.astype(np.float32), v), {}, TypeError, "float64"),
        ((T.tolist(), v), {}, TypeError, "numpy array"),
        ((T, v[:5]), {}, ValueError, "broadcast"),
        ((T.reshape(2, 4, 9), v), {}, ValueError, "broadcast"),
        ((T[0, 0, ...], v), {}, ValueError, "shape ()"),
        ((T,), {}, TypeError, "takes 2 inputs"),
        ((T, v), {"out": np.empty((8, 4))}, ValueError, "Vec3"),
        ((T, v), {"out": np.empty((7, 3))}, ValueError, "(8, 3)"),
        ((T, v), {"out": np.empty((8, 3), np.float32)}, TypeError, "float64"),
        ((T, v), {"out": (out, out)}, TypeError, "takes 1 arrays"),
        ((T, v), {"out": [out]}, TypeError, "not a numpy array"),
        ((T, v), {"out": np.broadcast_to(np.empty(3), (8, 3))}, ValueError, "read-only"),
        ((T, v), {"out": np.lib.stride_tricks.as_strided(out, (8, 3), (8, 8))}, ValueError,
         "overlapping elements"),
    ]  # fmt: skip
    for args, kwargs, error, says in cases:
        before = out.copy()
        with pytest.raises(error, match=re.escape(says)):
            clib.ht_apply(*args, **kwargs)
        assert np.array_equal(out, before, equal_nan=True)  # refused before C ran
    with pytest.raises(TypeError, match="float32"):
        clib.ht_apply_f32(T, v)
    x = _inputs("puma_ik", 4) if "puma_ik" in OPS else None
    if x is not None:
        theta = np.empty((4, 6))
        with pytest.raises(ValueError, match="overlaps another output"):
            clib.puma_ik(*x.values(), out=(theta, theta[:, :2]))


@pytest.mark.parametrize("dtype", [np.float64, np.float32], ids=["f64", "f32"])
def test_c_wrappers_take_every_layout_the_gufuncs_take(dtype: type, clib) -> None:  # noqa: ANN001
    """Fortran order, values strided within an element, 3-D and broadcast leading
    axes, negative strides, an output that is an input (in place), a Fortran out=,
    zero elements: the same values as the C on contiguous copies, bit for bit."""
    suffix = "_f32" if dtype == np.float32 else ""
    kernel = getattr(clib, "ht_compose" + suffix)
    x = _inputs("ht_compose", 24, dtype)
    T, U = x["T"], x["U"]

    def want(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        shape = np.broadcast_shapes(a.shape[:-1], b.shape[:-1]) + (9,)
        a = np.ascontiguousarray(np.broadcast_to(a, shape)).reshape(-1, 9)
        b = np.ascontiguousarray(np.broadcast_to(b, shape)).reshape(-1, 9)
        return kernel(a, b).reshape(shape)

    layouts = [
        (np.asfortranarray(T), U),
        (T, np.asfortranarray(U)[::-1]),
        (T[::2], U[::-2]),
        (np.repeat(T, 2, axis=1)[:, ::2], U),  # values strided within an element
        (T.reshape(4, 6, 9), U.reshape(4, 6, 9)),
        (T.reshape(4, 6, 9)[:, :1], U.reshape(4, 6, 9)),  # (4, 1, 9) against (4, 6, 9)
        (T[:4, None], U[None, :6]),  # (4, 1, 9) against (1, 6, 9)
        (np.asfortranarray(T.reshape(4, 6, 9)), U[0]),
        (T[:0], U[:0]),
        (T[:0].reshape(0, 5, 9), U[0]),
    ]
    for a, b in layouts:
        got = kernel(a, b)
        assert got.dtype == dtype and got.shape == want(a, b).shape, (a.shape, b.shape)
        assert np.array_equal(got, want(a, b)), (a.shape, a.strides, b.shape, b.strides)
    expected = want(T, U)
    out = np.asfortranarray(np.full((24, 9), np.nan, dtype))
    assert kernel(T, U, out=out) is out and np.array_equal(out, expected)
    in_place = T.copy()
    assert kernel(in_place, U, out=in_place) is in_place and np.array_equal(in_place, expected)
    wide = np.zeros((24, 20), dtype)
    wide[:, 11:] = U
    kernel(T, wide[:, 11:], out=wide[:, 2:11])  # bytes interleaved, elements apart
    assert np.array_equal(wide[:, 2:11], expected) and np.array_equal(wide[:, 11:], U)
    out3 = np.empty((4, 6, 9), dtype)
    assert kernel(T.reshape(4, 6, 9), U.reshape(4, 6, 9), out=out3) is out3
    assert np.array_equal(out3.reshape(24, 9), expected)
    # the gufunc agrees on a 3-D, Fortran-ordered call
    import spatialkernels.batch as nb

    a, b = np.asfortranarray(T.reshape(4, 6, 9)), U.reshape(4, 6, 9)
    assert np.allclose(kernel(a, b), getattr(nb, "ht_compose" + suffix)(a, b), rtol=0, atol=1e-5)


def test_numba_gufuncs_reject_bad_arrays_naming_the_layout(nb) -> None:  # noqa: ANN001
    T, v = _inputs("ht_apply", 8).values()
    with pytest.raises(ValueError, match=re.escape("T: (..., 9) HT")):
        nb.ht_apply(T[:, :7], v)
    with pytest.raises(ValueError, match=re.escape("v: (..., 3) Vec3")):
        nb.ht_apply(T, np.ones((8, 4)))
    with pytest.raises(ValueError, match=re.escape("QV")):
        nb.ht_from_qv(np.ones((3, 6)))
    with pytest.raises(ValueError):  # numpy: the loop dimensions do not broadcast
        nb.ht_apply(T, v[:5])
    with pytest.raises(TypeError, match="ht_apply"):  # no loop for complex numbers
        nb.ht_apply(T.astype(complex), v)
    assert nb.ht_apply_f32(T, v).dtype == np.float32  # computes in float32 from float64
    with pytest.raises(ValueError):
        nb.ht_apply(T, v, out=np.empty((8, 4)))
    with pytest.raises(AttributeError):
        _ = nb.no_such_kernel


# ---- the C toolchain and cbatch's temporary folders ------------------------------------------


def _compiler() -> str:
    cc = shutil.which("cc") or shutil.which("gcc")
    assert cc is not None, "the tests need a C compiler"
    return cc


def test_toolchain_honours_cc_and_says_in_one_line_what_is_missing(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    src = tmp_path / "one.c"
    src.write_text("#ifndef SG_FROM_CC\n#error $CC was not used\n#endif\nint sg_one(void);\n"
                   "int sg_one(void) { return 1; }\n")  # fmt: skip
    monkeypatch.setenv("CC", f"{_compiler()} -DSG_FROM_CC")  # a compiler with words
    lib = toolchain.compile_shared([src], tmp_path / "out", "one", ("-shared", "-fPIC"))
    assert lib == tmp_path / "out" / "libone.so" and lib.is_file()
    monkeypatch.setenv("CC", "no-such-compiler-here")
    with pytest.raises(UserError, match=r"\$CC is 'no-such-compiler-here'"):
        toolchain.find_compiler()
    monkeypatch.delenv("CC")
    monkeypatch.setenv("PATH", str(tmp_path))  # no cc nor gcc there
    with pytest.raises(UserError, match="no C compiler: install cc or gcc"):
        toolchain.find_compiler()
    monkeypatch.undo()
    monkeypatch.delenv("CC", raising=False)
    bad = tmp_path / "bad.c"
    bad.write_text("int sg_bad(void);\nint sg_bad(void) { return undeclared_name; }\n")
    with pytest.raises(UserError, match="failed to compile bad.c: .*undeclared_name") as err:
        toolchain.compile_shared([bad], tmp_path / "out", "bad", ("-shared", "-fPIC"))
    assert "\n" not in str(err.value)


def _tiny_sources(folder: Path, batch: str) -> Path:
    folder.mkdir()
    (folder / "spatialkernels.c").write_text(
        "double sg_one(void);\ndouble sg_one(void) { return 1.0; }\n"
    )
    (folder / "spatialkernels_batch.c").write_text(batch)
    return folder


def test_load_leaves_no_temporary_folder_behind(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Neither a load nor a failed compile leaves its folder in the temp directory."""
    temp = tmp_path / "temp"
    temp.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(temp))
    flags = ("-std=c99", "-shared", "-fPIC")  # cached per source folder: each is new
    src = _tiny_sources(
        tmp_path / "c", "double sg_two(void);\ndouble sg_two(void) { return 2.0; }\n"
    )
    before = sorted(temp.iterdir())
    lib = cbatch.load([], source_dir=src, flags=flags)
    lib.cdll.sg_two.restype = ctypes.c_double
    assert lib.cdll.sg_two() == 2.0  # loaded, and still usable once its file is gone
    assert sorted(temp.iterdir()) == before == []
    broken = _tiny_sources(tmp_path / "broken", "#error broken on purpose\n")
    with pytest.raises(UserError, match="broken on purpose"):
        cbatch.load([], source_dir=broken, flags=flags)
    assert sorted(temp.iterdir()) == before


def test_generated_c_is_found_or_the_message_says_what_to_do(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    assert (cbatch.generated_c_dir() / "spatialkernels_batch.c").is_file()
    monkeypatch.setattr(cbatch, "GENERATED_C", Path("/nonexistent/generated/c"))
    monkeypatch.setattr(cbatch, "PACKAGE", "no_such_package_here")
    with pytest.raises(UserError, match="pip install"):
        cbatch.generated_c_dir()


# ---- threads -------------------------------------------------------------------------------------


def test_openmp_and_parallel_variants_agree(tmp_path: Path, nb) -> None:  # noqa: ANN001
    n = 20_000  # above the OpenMP threshold
    x = _inputs("qv_compose", n)
    want = nb.qv_compose(x["A"], x["B"])
    assert np.array_equal(nb.qv_compose_parallel(x["A"], x["B"]), want)
    assert np.array_equal(nb.ht_from_qv_f32_parallel(x["A"].astype(np.float32)),
                          nb.ht_from_qv_f32(x["A"].astype(np.float32)))  # fmt: skip
    try:
        lib = cbatch.load(openmp=True)
    except UserError as exc:
        if "fopenmp" in str(exc) or "omp" in str(exc):
            pytest.skip("the C compiler has no OpenMP")
        raise
    assert np.array_equal(lib.qv_compose(x["A"], x["B"]), want)


def test_gufuncs_work_with_dask(nb) -> None:  # noqa: ANN001
    da = pytest.importorskip("dask.array")
    x = _inputs("qv_apply", 100)
    T = da.from_array(x["T"], chunks=(30, 7))
    v = da.from_array(x["v"], chunks=(30, 3))
    got = da.apply_gufunc(nb.qv_apply, nb.qv_apply.signature, T, v, output_dtypes=float)
    assert np.array_equal(got.compute(), nb.qv_apply(x["T"], x["v"]))
    conv = da.apply_gufunc(nb.ht_from_qv, nb.ht_from_qv.signature, T, output_dtypes=float,
                           output_sizes={"ht": 9})  # fmt: skip
    assert np.array_equal(conv.compute(), nb.ht_from_qv(x["T"]))


# ---- the benchmark ----------------------------------------------------------------------------


def test_bench_smoke_run(tmp_path: Path) -> None:
    subject = catalogue(["ht_apply", "qv_apply", "ht_inverse", "qv_inverse"])
    rows = bench.run(subject, [64], repeats=3, out=tmp_path, sample_seconds=1e-4,
                     echo=lambda _: None)  # fmt: skip
    assert {r.kernel for r in rows} == {"ht_apply", "qv_apply", "ht_inverse", "qv_inverse"}
    for r in rows:
        for column in ("C", "numba", "floor", "hand C", "numpy"):
            assert r.figures[column].median > 0, (r.kernel, column)
    text = (tmp_path / "bench.md").read_text()
    assert "C/floor" in text and "HT/QV" in text and "| apply | 0.90 |" in text
    assert "| `ht_apply` | 15 mul, 12 add | 64 |" in text  # the count beside the times
    forms = text[text.index("### Batched forms, float64 and float32"):]
    assert "| C soa/floor | C soa f32/floor f32 |" in forms
    for name in ("ht_apply", "qv_apply", "ht_inverse", "qv_inverse"):
        cells = next(line for line in forms.splitlines() if line.startswith(f"| `{name}` |"))
        assert "| - |" not in cells, cells  # every form timed, every ratio taken
    assert (tmp_path / "bench.svg").exists() or (tmp_path / "bench.png").exists()
    assert chart_svg(rows).startswith("<svg")


def test_bench_main_rejects_bad_arguments(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    assert bench.main(["--ops", "no_such_kernel", "--out", str(tmp_path)]) == 2
    assert "unknown kernel no_such_kernel" in capsys.readouterr().err
    assert bench.main(["--n", "ten", "--out", str(tmp_path)]) == 2


def test_bench_runs_from_a_plain_install(tmp_path: Path) -> None:
    """What ``pip install .`` installs (the packages and their data, built by
    setuptools from pyproject.toml) runs ``spatialgen bench`` away from the checkout."""
    tree = tmp_path / "tree"
    ignore = shutil.ignore_patterns("__pycache__", "*.so")
    for name in ("pyproject.toml", "README.md"):
        tree.mkdir(exist_ok=True)
        shutil.copy(REPO / name, tree / name)
    for name in ("spatialgen", "templates", "generated"):
        shutil.copytree(REPO / name, tree / name, ignore=ignore)
    lib = tmp_path / "site"
    done = subprocess.run(
        [sys.executable, "-c", "from setuptools import setup; setup()", "-q", "build_py",
         "--build-lib", str(lib)],
        cwd=tree, capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert (lib / "spatialkernels" / "c" / "spatialkernels_batch.c").is_file()
    away = tmp_path / "away"
    away.mkdir()
    env = {**os.environ, "PYTHONPATH": str(lib)}  # before the editable install's finder
    done = subprocess.run(
        [sys.executable, "-m", "spatialgen.cli", "bench", "--n", "16", "--repeats", "1",
         "--sample-seconds", "0.0001", "--ops", "qv_inverse", "--out", str(away / "b")],
        cwd=away, env=env, capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "HT/QV" in (away / "b" / "bench.md").read_text()


def test_common_layouts_take_one_compiled_call(clib, monkeypatch: pytest.MonkeyPatch) -> None:  # noqa: ANN001
    """1-D and 2-D arrays with contiguous elements (rows strided, reversed or
    broadcast) never reach the general path: the per-call overhead that
    scripts/cbatch_overhead.py measures is the front's alone."""
    kernel = clib.ht_compose
    x = _inputs("ht_compose", 12)
    T, U = x["T"], x["U"]
    want = kernel(T, U)

    def general(*args: object) -> None:
        raise AssertionError("took the general path")

    monkeypatch.setattr(cbatch.CBatchKernel, "_general", general)
    wide = np.zeros((12, 20))
    wide[:, 2:11] = T
    out = np.empty((12, 9))
    assert np.array_equal(kernel(wide[:, 2:11], U), want)
    assert np.array_equal(kernel(T[::-1], U[::-1]), want[::-1])
    assert kernel(T, U, out=out) is out and np.array_equal(out, want)
    assert np.array_equal(kernel(T[0], U[0]), want[0])
    assert np.array_equal(kernel(T[:1], U), kernel(np.tile(T[0], (12, 1)), U))
    if "puma_ik" in OPS:  # two outputs, allocated
        theta, flags = clib.puma_ik(*_inputs("puma_ik", 3).values())
        assert theta.shape == (3, 6) and flags.shape == (3, 2)
