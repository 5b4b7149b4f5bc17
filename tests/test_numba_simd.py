"""The Numba batch forms as the emitter now writes them (issue 12): the
structure-of-arrays ``k_soa`` loops vectorize across elements and give the
gufuncs' results bit for bit; the gufunc loops run the element body inline (no
call per element) and, over C-contiguous elements, vectorize across elements too;
both check their arguments.

The package under test is emitted afresh from a few operations (not the committed
``generated/``), so that these tests follow the templates and the runtime.

Vectorization is read off the optimized LLVM IR of each ``_soa`` loop, which LLVM
vectorizes for the host CPU: the test asks for a vector of the loop's real type of
any width (``<4 x double>`` with AVX2 or AVX-512, whose 256-bit preference LLVM
keeps; ``<2 x double>`` with SSE2 alone), so it holds on every x86-64 and AArch64
host (each has 128-bit SIMD at least); a scalar-only loop fails it anywhere.
"""

from __future__ import annotations

import importlib
import inspect
import pickle
import re
import tempfile
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType

import numba
import numpy as np
import pytest

from spatialgen import pipeline
from spatialgen.emit import EmitContext, emit
from spatialgen.pipeline import default_operations
from spatialgen.samples import sample_inputs
from spatialgen.verify import package_alias, relative_error

OPS = default_operations()
# the kernels the targets name, one whose output layout no input has (a
# shape template), one with a sign-checked input and two outputs, one with a sqrt
NAMES = ["ht_apply", "qv_apply", "ht_compose", "qv_compose", "ht_from_qv", "puma_ik",
         "qv_compose_normalized"]  # fmt: skip
VECTORIZED = ["ht_apply", "qv_apply", "ht_compose", "qv_compose"]
DTYPES = [np.float64, np.float32]
REAL = {np.float64: "double", np.float32: "float"}


@pytest.fixture(scope="module")
def batch() -> Iterator[ModuleType]:
    """``batch`` of a package emitted from NAMES, importable by name while the tests run."""
    ops = [OPS[n] for n in NAMES]
    units = pipeline.schedule_kernels(
        [pipeline.compile_operation(op) for op in ops],
        [pipeline.compile_operation(op, precision="float32").kernel for op in ops],
        None,
    )
    emission = emit(units, EmitContext("spatialkernels", "paper"), ("numba",))
    with tempfile.TemporaryDirectory(prefix="spatialgen-simd-") as tmp:
        root = Path(tmp)
        for rel, text in emission.files.items():
            (root / rel).parent.mkdir(parents=True, exist_ok=True)
            (root / rel).write_text(text)
        with package_alias(root, "spatialkernels") as alias:
            yield importlib.import_module(f"{alias}.batch")


def _inputs(name: str, n: int, dtype: type) -> list[np.ndarray]:
    """Valid (n, size) inputs of ``name`` (a unit axis where the kernel needs one)."""
    sample = sample_inputs(OPS[name], n, seed=n)
    return [np.ascontiguousarray(sample[p.name], dtype=dtype) for p in OPS[name].inputs]


def _soa(arrays: list[np.ndarray]) -> list[np.ndarray]:
    return [np.ascontiguousarray(a.T) for a in arrays]


def _tuple(result: object) -> tuple[np.ndarray, ...]:
    return result if isinstance(result, tuple) else (result,)  # type: ignore[return-value]


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("name", VECTORIZED)
def test_soa_loop_is_vectorized(batch: ModuleType, name: str, dtype: type) -> None:
    """The optimized IR of the loop holds vectors of the loop's real type."""
    loop = getattr(batch, f"{name}_soa").loop(np.dtype(dtype))
    ir = loop.inspect_llvm(loop.signatures[0])
    widths = {int(w) for w in re.findall(rf"<(\d+) x {REAL[dtype]}>", ir)}
    assert widths and max(widths) >= 2, f"{name}_soa ({dtype.__name__}) is not vectorized"


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("name", NAMES)
def test_soa_is_the_gufunc_bit_for_bit(batch: ModuleType, name: str, dtype: type) -> None:
    """The same instructions per element in the same order, vectorized or not: the
    same bits as the gufunc (whose loop is the scalar body), NaN where it has NaN."""
    n = 203  # not a multiple of the vector width: the loop's remainder runs too
    ins = _inputs(name, n, dtype)
    want = _tuple(getattr(batch, name)(*ins))
    got = _tuple(getattr(batch, f"{name}_soa")(*_soa(ins)))
    assert len(got) == len(want)
    for g, w in zip(got, want, strict=True):
        assert g.dtype == dtype and g.shape == w.T.shape
        assert np.array_equal(g.T, w, equal_nan=True)


@pytest.mark.parametrize("name", ["qv_compose", "puma_ik"])  # one output, two outputs
def test_soa_read_only_inputs_give_the_same_bits(batch: ModuleType, name: str) -> None:
    """The fast loop takes writable inputs (an exact match for Numba's dispatcher); a
    read-only input adds the loop's read-only signature, same results, after which the
    compiled loop takes read-only inputs itself (the fast path, not a TypeError)."""
    ins = _soa(_inputs(name, 37, np.float64))
    k = getattr(batch, f"{name}_soa")
    want = _tuple(k(*ins))
    for frozen in (ins[:1], ins):  # one of the inputs read-only, then all of them
        for a in frozen:
            a.flags.writeable = False
        got = _tuple(k(*ins))
        assert all(np.array_equal(g, w, equal_nan=True) for g, w in zip(got, want, strict=True))
        outs = tuple(np.empty_like(w) for w in want)
        given = outs if len(outs) > 1 else outs[0]
        assert k(*ins, out=given) is given
        assert all(np.array_equal(o, w, equal_nan=True) for o, w in zip(outs, want, strict=True))
    loop = k.loop(np.dtype(np.float64))
    assert len(loop.signatures) == 2
    outs = tuple(np.empty_like(w) for w in want)
    assert loop(*ins, *outs) == 0
    assert all(np.array_equal(o, w, equal_nan=True) for o, w in zip(outs, want, strict=True))


def test_soa_out_in_place_and_pickle(batch: ModuleType) -> None:
    """out= is written and returned; an out= that is an input is computed into a
    buffer first; the form pickles as a reference to its module's attribute."""
    A, B = _soa(_inputs("qv_compose", 64, np.float64))
    want = batch.qv_compose_soa(A, B)
    out = np.empty_like(want)
    assert batch.qv_compose_soa(A, B, out=out) is out and np.array_equal(out, want)
    assert batch.qv_compose_soa(A, B, out=A) is A and np.array_equal(A, want)
    assert pickle.loads(pickle.dumps(batch.qv_apply_soa)) is batch.qv_apply_soa
    assert "qv_apply_soa" in dir(batch) and "(7, N)" in (batch.qv_apply_soa.__doc__ or "")
    assert str(inspect.signature(batch.qv_apply_soa)) == "(T, v, /, *, out=None)"


def test_soa_rejects_bad_arrays_naming_the_layout(batch: ModuleType) -> None:
    T, v = _soa(_inputs("qv_apply", 8, np.float64))
    k = batch.qv_apply_soa
    with pytest.raises(ValueError, match=re.escape("T has shape (6, 8)") + ".*" +
                       re.escape("shape (7, N), QV [s, x, y, z, px, py, pz], component-major")):
        k(T[:6], v)
    with pytest.raises(ValueError, match=re.escape("v has shape (3, 5) (N = 8)")):
        k(T, v[:, :5])
    with pytest.raises(ValueError, match=re.escape("T has shape (1, 7, 8) (the first input is")):
        k(T[None], v)
    with pytest.raises(ValueError, match="T has shape \\(8, 7\\)"):  # (N, 7), not (7, N)
        k(np.ascontiguousarray(T.T), v)
    with pytest.raises(ValueError, match="not C-contiguous"):  # X.T of an (N, size) array
        k(np.ascontiguousarray(T.T).T, v)
    with pytest.raises(TypeError, match="v has dtype float32"):
        k(T, v.astype(np.float32))
    with pytest.raises(TypeError, match="T has dtype int64"):
        k(T.astype(np.int64), v)
    with pytest.raises(TypeError, match="T is a list, not a numpy array"):
        k(T.tolist(), v)
    with pytest.raises(TypeError, match="takes 2 inputs"):
        k(T)
    with pytest.raises(TypeError, match="out has dtype float32"):
        k(T, v, out=np.empty((3, 8), np.float32))
    read_only = np.empty((3, 8))
    read_only.flags.writeable = False
    with pytest.raises(ValueError, match="out is read-only"):
        k(T, v, out=read_only)
    pose, config = _soa(_inputs("puma_ik", 8, np.float64))
    config[1, 3] = 0.0
    with pytest.raises(ValueError, match="each element of config must be"):
        batch.puma_ik_soa(pose, config)


def test_soa_loop_refuses_a_wrong_shape_untouched(batch: ModuleType) -> None:
    """The compiled loop checks every operand's shape itself (so that the common call
    runs few Python checks): 1 and nothing written when one is wrong, else 0."""
    T, v = _soa(_inputs("qv_apply", 8, np.float64))
    loop = batch.qv_apply_soa.loop(np.dtype(np.float64))
    out = np.full((3, 8), 7.0)
    for args in ((T[:6], v), (T, np.ascontiguousarray(v[:, :5])), (T, v[:2])):
        assert loop(*args, out) == 1
        assert np.all(out == 7.0)
    short = np.full((3, 5), 7.0)
    assert loop(T, v, short) == 1 and np.all(short == 7.0)
    assert loop(T, v, out) == 0 and np.array_equal(out, batch.qv_apply_soa(T, v))


@pytest.mark.parametrize("dtype", DTYPES)
def test_gufunc_loops_check_sizes_signs_and_strides(batch: ModuleType, dtype: type) -> None:
    """The loops compiled as C callbacks: a core dimension of the wrong size and a
    bad sign are ValueErrors naming the layout; any strides give the same bits."""
    T, v = _inputs("ht_apply", 16, dtype)
    with pytest.raises(ValueError, match=re.escape("T: (..., 9) HT")):
        batch.ht_apply(T[:, :7], v)
    with pytest.raises(ValueError, match=re.escape("QV")):
        batch.ht_from_qv(np.ones((3, 6), dtype))
    pose, config = _inputs("puma_ik", 16, dtype)
    config[5, 2] = 0.5
    with pytest.raises(ValueError, match="each element of config must be"):
        batch.puma_ik(pose, config)
    want = batch.ht_apply(T, v)
    fortran = batch.ht_apply(np.asfortranarray(T), np.asfortranarray(v))  # values strided
    assert np.array_equal(fortran, want)
    assert np.array_equal(batch.ht_apply(T[::-1], v[::-1])[::-1], want)
    assert np.array_equal(batch.ht_apply(T[0], v), batch.ht_apply(np.tile(T[0], (16, 1)), v))
    assert np.array_equal(batch.ht_apply_parallel(T, v), want)
    U = _inputs("ht_from_qv", 16, dtype)[0]
    assert np.array_equal(batch.ht_from_qv_parallel(U), batch.ht_from_qv(U))


def test_gufunc_loop_runs_the_body_inline(batch: ModuleType) -> None:
    """The loop's optimized IR calls no function per element: the element body is
    inlined, each operand read at constant offsets (Numba's own gufunc wrapper
    called the element function once per element)."""
    for name in ("qv_apply", "ht_compose"):
        loop = numba.cfunc(_LOOP(batch), error_model="numpy")(getattr(batch, f"__loop_{name}"))
        called = set(re.findall(r"call \S+ @([\w.$]+)\(", loop.inspect_llvm()))
        # the C callback's entry calls the loop; the error path calls Python's C API
        others = {c for c in called if "loop" not in c and not c.startswith(("Py", "numba_"))}
        assert others == set(), others


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("name", VECTORIZED)
def test_gufunc_loop_over_packed_elements_is_vectorized(
    batch: ModuleType, name: str, dtype: type
) -> None:
    """Operands of C-contiguous elements (the common case) take a loop at constant
    steps, which LLVM vectorizes across elements: the optimized IR of the loop holds
    vectors of its real type. (With the steps read at run time it held none.)"""
    suffix = "_f32" if dtype == np.float32 else ""
    loop = numba.cfunc(_LOOP(batch), error_model="numpy")(
        getattr(batch, f"__loop_{name}{suffix}")
    )
    widths = {int(w) for w in re.findall(rf"<(\d+) x {REAL[dtype]}>", loop.inspect_llvm())}
    assert widths and max(widths) >= 2, f"{name}'s gufunc loop ({dtype.__name__}) is scalar"


def test_soa_agrees_with_the_reference_in_float32(batch: ModuleType) -> None:
    """Float32 arithmetic throughout (float32 literals and functions): within the
    float32 tolerance of the float64 result, and not the float64 result rounded."""
    A, B = _inputs("qv_compose_normalized", 500, np.float32)
    got = batch.qv_compose_normalized_soa(*_soa([A, B]))
    want = batch.qv_compose_normalized_soa(*_soa([A.astype(np.float64), B.astype(np.float64)]))
    assert relative_error(got.T, want.T) < 2e-5
    assert not np.array_equal(got, want.astype(np.float32))


@pytest.mark.parametrize("dtype", DTYPES)
def test_parallel_forms_split_the_loop_and_give_its_bits(batch: ModuleType, dtype: type) -> None:
    """``k_parallel`` runs the kernel's own loop on parts of the elements, one part per
    thread: the same bits as ``k`` for many elements, leading dimensions, a broadcast
    operand and strided ones; a bad core size is the same ValueError."""
    A, B = _inputs("qv_compose", 60_000, dtype)
    assert np.array_equal(batch.qv_compose_parallel(A, B), batch.qv_compose(A, B))
    A3, B3 = A.reshape(30, 2000, 7), B.reshape(30, 2000, 7)
    assert np.array_equal(batch.qv_compose_parallel(A3, B3), batch.qv_compose(A3, B3))
    assert np.array_equal(batch.qv_compose_parallel(A[0], B), batch.qv_compose(A[0], B))
    assert np.array_equal(batch.qv_compose_parallel(A[::-3], np.asfortranarray(B[::3])),
                          batch.qv_compose(A[::-3], np.asfortranarray(B[::3])))  # fmt: skip
    T = _inputs("ht_from_qv", 60_000, dtype)[0]
    assert np.array_equal(batch.ht_from_qv_parallel(T), batch.ht_from_qv(T))
    with pytest.raises(ValueError, match=re.escape("A: (..., 7) QV")):
        batch.qv_compose_parallel(A[:, :6], B[:, :6])


def _LOOP(batch: ModuleType) -> object:  # noqa: N802 - the runtime's constant
    """numpy's inner-loop signature, as the package's runtime declares it."""
    return importlib.import_module(f"{batch.__package__}._jit").LOOP
