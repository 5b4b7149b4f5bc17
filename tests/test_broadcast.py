"""Broadcast inputs in the C batch functions: an input of stride 0 is read once,
and what depends on it alone is computed once, before the loop.

The C is emitted afresh from the kernels (not read from the committed
``generated/``), so that these tests check the emitter at hand:

* each broadcast function holds the scalar body split in two: the statements that
  read only the broadcast input, before the loop, and the others in the loop, in
  the scalar order; the general loop is still exactly the scalar body;
* its results are those of the general loop bit for bit, for every kernel, each
  input broadcast, in float64 and float32, with contiguous and strided operands;
* the public function takes it exactly when a stride is 0 (an instrumented copy
  counts the calls), and reads no input for an empty batch;
* the counts its documentation states are those of the operators it runs, and the
  cost model (once per batch, per element, break-even N) adds up;
* the file compiles as C++ and with OpenMP.
"""

from __future__ import annotations

import ctypes
import re
import shutil
import subprocess
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from test_cost_model import count_c_statement

from spatialgen import cbatch, toolchain
from spatialgen.cost import CLASSES, FMA, PAPER, Counts
from spatialgen.emit.base import FLOAT32, FLOAT64, EmitContext
from spatialgen.emit.batch import (
    MAX_SPECIALIZED,
    ONE_TO_MANY,
    Conversion,
    Route,
    break_even,
    broadcast_markdown,
    broadcast_splits,
    conversions,
    route_cost,
    split,
)
from spatialgen.emit.c import CTarget
from spatialgen.emit.unit import Unit
from spatialgen.ir import Input, Kernel
from spatialgen.pipeline import default_operations
from spatialgen.samples import sample_inputs
from spatialgen.spec import Operation
from spatialgen.verify import TOLERANCES, relative_error

OPS = default_operations()
PREFIX = "spatialkernels_"
N = 37  # elements per call: not a multiple of any vector width


@pytest.fixture(scope="module")
def c_dir(
    kernels: dict[str, tuple[Kernel, Kernel]], tmp_path_factory: pytest.TempPathFactory
) -> Path:
    """The C target's files for every operation, written to a temporary folder."""
    from spatialgen.cost import costed

    units = [Unit(costed(k64), k32) for k64, k32 in kernels.values()]
    emission = CTarget().render(units, EmitContext("spatialkernels", "paper"))
    root = tmp_path_factory.mktemp("broadcast")
    for path, text in emission.files.items():
        (root / path).parent.mkdir(parents=True, exist_ok=True)
        (root / path).write_text(text)
    return root / "c"


# GCC (12, x86-64 with FMA) lets its basic-block vectorizer fuse a product and an
# alternating sum into vfmaddsub even where -std=c99 turns contraction off: a
# value computed once before a loop of stores may then differ by an ulp from the
# same statements in the loop. Without that vectorizer the C's own semantics hold,
# which the bit-for-bit test checks; the shipped flags are checked to tolerance.
EXACT_FLAGS = (*cbatch.FLAGS, "-fno-tree-slp-vectorize")


@pytest.fixture(scope="module", params=[EXACT_FLAGS, cbatch.FLAGS], ids=["exact", "shipped"])
def clib(c_dir: Path, request: pytest.FixtureRequest) -> tuple[ctypes.CDLL, bool]:
    """The library, and whether its flags promise results bit for bit."""
    lib = cbatch.load(source_dir=c_dir, flags=request.param)
    return lib.cdll, request.param == EXACT_FLAGS


_FUNCTION = re.compile(r"^(static )?void (\w+)\([^)]*\)\n\{\n(.*?)\n\}$", re.M | re.S)


def _functions(c_dir: Path) -> dict[str, list[str]]:
    """Every function's statements (stripped lines), by name, of both C sources."""
    found = {}
    for stem in ("spatialkernels.c", "spatialkernels_batch.c"):
        for _, name, body in _FUNCTION.findall((c_dir / stem).read_text()):
            found[name] = [line.strip() for line in body.splitlines()]
    return found


def _cases() -> Iterator[tuple[str, str]]:
    for name, op in OPS.items():
        for p in op.inputs:
            yield name, p.name


def _reads(lines: list[str], port: str) -> bool:
    return any(re.search(rf"(?<![\w.]){re.escape(port)}\[", s) for s in lines)


# ---- the text: the scalar body split in two ----------------------------------------------------


@pytest.mark.parametrize("precision", ["", "_f32"], ids=["f64", "f32"])
def test_broadcast_loop_is_the_scalar_body_minus_what_runs_once(
    c_dir: Path, precision: str
) -> None:
    funcs = _functions(c_dir)
    for name, op in OPS.items():
        scalar = funcs[f"{PREFIX}{name}{precision}"]
        public = funcs[f"{PREFIX}{name}_batch{precision}"]
        nports = len(op.inputs) + len(op.outputs)
        # the general loop, as tests/test_batch.py checks it in generated/
        start = next(i for i, line in enumerate(public) if line.startswith("for ("))
        assert public[start + 1 + nports : -1] == scalar, name
        for p in op.inputs:
            helper = f"{PREFIX}{name}_batch{precision}_{p.name}_once"
            body = funcs[helper]
            assert f"if ({p.name}_stride == 0 && n > 0) {{" in public, helper
            assert body[0].endswith(f"*const {p.name} = {p.name}_base;"), helper
            loop = next(i for i, line in enumerate(body) if line.startswith("for ("))
            once = body[1 : loop - 3]  # before the OpenMP pragma's three lines
            each = body[loop + nports : -1]  # after the other operands' pointers
            pointers = body[loop + 1 : loop + nports]
            assert all(f"{q.name}_base + i * {q.name}_stride" in line
                       for q, line in zip([q for q in (*op.inputs, *op.outputs) if q != p],
                                          pointers, strict=True)), helper  # fmt: skip
            assert each == [s for s in scalar if s not in once], helper
            assert sorted(once + each) == sorted(scalar), helper
            assert once == [s for s in scalar if s in once], helper  # in the scalar order
            others = [q.name for q in op.inputs if q != p]
            assert not any(_reads(once, q) for q in others), helper
            assert not any("(void)" in s for s in once), helper


def test_what_runs_once_is_read_off_the_dependency_graph(kernels) -> None:  # noqa: ANN001
    """The invariant instructions read only the broadcast input, literals and one
    another; every other instruction reads something that varies."""
    ht_apply, _ = kernels["ht_apply"]
    s = split(ht_apply, {"T"})
    assert len(s.once) == 9 and s.counts() == (Counts(mul=6, add=3), Counts(mul=9, add=9))
    for name, (k, _) in kernels.items():
        for p in k.inputs:
            s = split(k, {p.name})
            once = {ins.dest for ins in s.once}
            assert len(s.once) + len(s.each) == len(k.body)
            for ins in s.once:
                assert all(not isinstance(a, Input) or a.port == p.name for a in ins.args)
                assert all(a in once for a in ins.temps())
            for ins in s.each:
                inputs = [a for a in ins.args if isinstance(a, Input)]
                varies = any(a.port != p.name for a in inputs)
                assert varies or any(t not in once for t in ins.temps()), (name, ins)
            # under the paper's rules the two parts add up to the kernel
            a, b = s.counts()
            total = PAPER.count(k).as_dict()
            assert {c: a.as_dict()[c] + b.as_dict()[c] for c in CLASSES} == total, name
            # under fma's, a product computed once fuses with no sum in the loop
            a, b = s.counts(FMA)
            assert a.total + b.total >= FMA.count(k).total, name
        assert [len(s.once) for s in broadcast_splits(k)] == sorted(
            (len(split(k, {p.name}).once) for p in k.inputs), reverse=True
        )[:MAX_SPECIALIZED]  # fmt: skip


def test_stated_counts_are_the_operators_of_the_broadcast_loops(c_dir: Path, kernels) -> None:  # noqa: ANN001
    """The header's "X_stride == 0" lines state, for each broadcast function, what
    its statements before and inside the loop count by the paper's rules."""
    header = (c_dir / "spatialkernels_batch.h").read_text()
    funcs = _functions(c_dir)
    for name, op in OPS.items():
        k = kernels[name][0]
        for p in op.inputs:
            body = funcs[f"{PREFIX}{name}_batch_{p.name}_once"]
            loop = next(i for i, line in enumerate(body) if line.startswith("for ("))
            parts = []
            for lines in (body[1 : loop - 3], body[loop:]):
                c = dict.fromkeys(CLASSES, 0)
                for line in lines:
                    m = re.match(r"^const (?:double|int) _t\d+ = (.+);$", line)
                    if m and (kind := count_c_statement(m.group(1))) is not None:
                        c[kind] += 1
                parts.append(Counts(**c))
            assert tuple(parts) == split(k, {p.name}).counts(), (name, p.name)
            once, each = parts
            first = f"{once.summary()} once" if split(k, {p.name}).once else "only its loads once"
            stated = f" * {p.name}_stride == 0 ({p.name} broadcast): {first}; {each.summary()} "
            assert stated + "per element." in header, stated


# ---- the results: bit for bit those of the general loop ----------------------------------------


def _inputs(name: str, n: int, dtype: type) -> dict[str, np.ndarray]:
    x = sample_inputs(OPS[name], n, seed=n + len(name))
    if "k" in x:  # the axis of *_from_axis_angle must be a unit vector
        x["k"] /= np.linalg.norm(x["k"], axis=1, keepdims=True)
    return {k: v.astype(dtype) for k, v in x.items()}


def _run(lib: ctypes.CDLL, symbol: str, n: int, arrays: list[np.ndarray],
         strides: list[int]) -> None:  # fmt: skip
    """Call the batch function ``symbol`` on ``n`` elements of ``arrays`` (inputs, then
    outputs) with these strides, in values."""
    fn = getattr(lib, symbol)
    fn.restype = None
    args: list[object] = [ctypes.c_ssize_t(n)]
    for a, s in zip(arrays, strides, strict=True):
        args += [ctypes.c_void_p(a.ctypes.data), ctypes.c_ssize_t(s)]
    fn(*args)


def _routed(name: str, port: str, kernels) -> Conversion | None:  # noqa: ANN001
    route = conversions({n: k64 for n, (k64, _) in kernels.items()}).get(name)
    return route if route is not None and route.port == port else None


def _by_route(lib: ctypes.CDLL, route: Conversion, one: np.ndarray, ins: list[np.ndarray],
              n: int, suffix: str) -> list[np.ndarray]:  # fmt: skip
    """What ``route`` gives, run by hand: its conversions on ``one``, then its kernel's
    batch with the converted value broadcast (the other inputs contiguous)."""
    value = one
    for name in route.route.convert:
        size = OPS[name].outputs[0].layout.size
        into = np.full(size, np.nan, one.dtype)
        _run(lib, f"{PREFIX}{name}_batch{suffix}", 1, [value, into], [value.size, size])
        value = into
    target = OPS[route.route.kernel]
    by_name = {p.name: a for p, a in zip(OPS[route.kernel].inputs, ins, strict=True)}
    args = [value if p.name == route.route.port else by_name[p.name] for p in target.inputs]
    outs = [np.full((n, p.layout.size), np.nan, one.dtype) for p in target.outputs]
    strides = [0 if a is value else a.shape[1] for a in args] + [o.shape[1] for o in outs]
    _run(lib, f"{PREFIX}{route.route.kernel}_batch{suffix}", n, [*args, *outs], strides)
    return outs


@pytest.mark.parametrize("dtype", [np.float64, np.float32], ids=["f64", "f32"])
@pytest.mark.parametrize(("name", "port"), list(_cases()))
def test_broadcast_is_the_general_loop_bit_for_bit(
    clib: tuple[ctypes.CDLL, bool], kernels, name: str, port: str, dtype: type  # noqa: ANN001
) -> None:
    """One value of ``port`` for all N elements (stride 0) against the same value
    tiled (stride its size: the general loop), the other operands contiguous
    (called with literal strides) or strided by two values more (as given). Where
    the batch converts the input first (a QV applied to many points), the result is
    the route's bit for bit, and the general loop's to rounding; below the route's
    break-even it is the general loop's bit for bit."""
    lib, exact = clib
    op = OPS[name]
    suffix = "_f32" if dtype == np.float32 else ""
    symbol = f"{PREFIX}{name}_batch{suffix}"
    x = _inputs(name, N, dtype)
    route = _routed(name, port, kernels)
    if route is not None:
        _check_route(lib, route, op, x, port, dtype, symbol, suffix, exact)
        return
    one = x[port][5].copy()
    ins = [one if p.name == port else x[p.name] for p in op.inputs]
    tiled = [np.ascontiguousarray(np.broadcast_to(a, (N, a.shape[-1]))) for a in ins]
    sizes = [p.layout.size for p in (*op.inputs, *op.outputs)]
    outs = [np.full((N, p.layout.size), np.nan, dtype) for p in op.outputs]
    _run(lib, symbol, N, [*tiled, *outs], sizes)
    for pad in (0, 2):
        got = [np.full((N, p.layout.size + pad), np.nan, dtype) for p in op.outputs]
        wide = [a if a is one else np.pad(a, ((0, 0), (0, pad))) for a in ins]
        strides = [0 if a is one else a.shape[1] for a in (*wide,)] + [g.shape[1] for g in got]
        _run(lib, symbol, N, [*wide, *got], strides)
        for g, w in zip(got, outs, strict=True):
            g = g[:, : w.shape[1]]
            if exact:
                assert np.array_equal(g, w, equal_nan=True), (symbol, port, pad)
            else:
                tol = TOLERANCES[FLOAT32 if dtype == np.float32 else FLOAT64]
                assert relative_error(g, w.astype(np.float64)) <= tol, (symbol, port, pad)


def _check_route(lib: ctypes.CDLL, route: Conversion, op: Operation, x: dict[str, np.ndarray],
                 port: str, dtype: type, symbol: str, suffix: str,
                 exact: bool) -> None:  # fmt: skip
    one = x[port][5].copy()
    tol = TOLERANCES[FLOAT32 if dtype == np.float32 else FLOAT64]
    for n in (route.from_n - 1, route.from_n, N):
        ins = [one if p.name == port else x[p.name][:n] for p in op.inputs]
        outs = [np.full((n, p.layout.size), np.nan, dtype) for p in op.outputs]
        strides = [0 if a is one else a.shape[1] for a in ins] + [o.shape[1] for o in outs]
        _run(lib, symbol, n, [*ins, *outs], strides)
        tiled = [np.ascontiguousarray(np.broadcast_to(a, (n, a.shape[-1]))) for a in ins]
        general = [np.full_like(o, np.nan) for o in outs]
        _run(lib, symbol, n, [*tiled, *general], [a.shape[1] for a in (*tiled, *general)])
        for got, want in zip(outs, general, strict=True):
            assert relative_error(got, want.astype(np.float64)) <= tol, (symbol, n)
            if n < route.from_n and exact:  # not converted: the general loop's bits
                assert np.array_equal(got, want), (symbol, n)
        if n >= route.from_n:
            for got, want in zip(outs, _by_route(lib, route, one, ins, n, suffix), strict=True):
                assert np.array_equal(got, want), (symbol, n)


# ---- the dispatch: taken exactly when a stride is 0 --------------------------------------------


@pytest.fixture(scope="module")
def counted(c_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> ctypes.CDLL:
    """The batch library with each broadcast function counting its calls in
    ``sg_broadcast_calls``."""
    root = tmp_path_factory.mktemp("counted")
    for f in c_dir.iterdir():
        shutil.copy(f, root / f.name)
    source = root / "spatialkernels_batch.c"
    text = source.read_text()
    text = text.replace("#include <math.h>\n", "#include <math.h>\n\nlong sg_broadcast_calls;\n", 1)
    head = r"^(static void \w+_once\([^)]*\)\n\{\n)"
    text, hits = re.subn(head, r"\1    ++sg_broadcast_calls;\n",
                         text, flags=re.M)  # fmt: skip
    assert hits == 2 * sum(len(op.inputs) for op in OPS.values())
    source.write_text(text)
    lib = toolchain.compile_shared([root / "spatialkernels.c", source], root / "out", "counted",
                                   cbatch.FLAGS, include_dirs=[root])  # fmt: skip
    return ctypes.CDLL(str(lib))


@pytest.mark.parametrize("precision", ["", "_f32"], ids=["f64", "f32"])
def test_broadcast_function_is_taken_exactly_when_a_stride_is_0(
    counted: ctypes.CDLL, precision: str
) -> None:
    calls = ctypes.c_long.in_dll(counted, "sg_broadcast_calls")
    dtype = np.float32 if precision else np.float64
    for name, op in OPS.items():
        x = _inputs(name, 8, dtype)
        outs = [np.empty((8, p.layout.size), dtype) for p in op.outputs]
        arrays = [*(x[p.name] for p in op.inputs), *outs]
        sizes = [a.shape[1] for a in arrays]
        symbol = f"{PREFIX}{name}_batch{precision}"
        for i, p in enumerate(op.inputs):
            for contiguous in (True, False):
                before = calls.value
                strides = [0 if j == i else s * (1 if contiguous else -1) for j, s in
                           enumerate(sizes)]  # fmt: skip
                bases = [a if s >= 0 else a[-1:] for a, s in zip(arrays, strides, strict=True)]
                _run(counted, symbol, 8, bases, strides)
                assert calls.value == before + 1, (symbol, p.name, contiguous)
        before = calls.value
        _run(counted, symbol, 8, arrays, sizes)  # no stride 0: the general loop
        _run(counted, symbol, 0, arrays, [0] * len(arrays))  # nothing to do, nothing read
        assert calls.value == before, symbol


# ---- the cost model ----------------------------------------------------------------------------


def test_break_even_of_converting_one_transform_first(kernels) -> None:  # noqa: ANN001
    """QV given: converting to an HT once (ht_from_qv, then n = o x a once) pays from
    the third point on, 9 mul and 9 add per point against 15 and 15; HT given,
    converting to QV never does."""
    ks = {name: k for name, (k, _) in kernels.items()}
    qv = route_cost(Route("qv_apply", "T"), ks)
    via_ht = route_cost(Route("ht_apply", "T", ("ht_from_qv",)), ks)
    assert (qv.once, qv.each) == (Counts(), Counts(mul=15, add=15))
    conversion = PAPER.count(ks["ht_from_qv"])
    assert via_ht.once == Counts(mul=6 + conversion.mul, add=3 + conversion.add)
    assert via_ht.each == Counts(mul=9, add=9)
    n = break_even(qv, via_ht)
    assert (
        n is not None and via_ht.total(n) <= qv.total(n) and via_ht.total(n - 1) > qv.total(n - 1)
    )
    ht = route_cost(Route("ht_apply", "T"), ks)
    assert break_even(ht, route_cost(Route("qv_apply", "T", ("qv_from_ht",)), ks)) is None
    text = broadcast_markdown(ks)
    for label, _, _ in ONE_TO_MANY:
        assert f"| {label} |" in text
    assert "| `ht_apply` | T | 6 mul, 3 add | 9 mul, 9 add | 15 mul, 12 add |" in text
    assert f"| {n} |" in text and "| never |" in text


# ---- the languages -----------------------------------------------------------------------------


def test_broadcast_functions_compile_as_cpp_and_with_openmp(c_dir: Path, tmp_path: Path) -> None:
    cxx = shutil.which("g++") or shutil.which("c++")
    if cxx is None:
        pytest.skip("no C++ compiler")
    for source in ("spatialkernels_batch.c", "spatialkernels_batch.h"):
        done = subprocess.run(
            [cxx, "-Wall", "-Wextra", "-Wpedantic", "-Werror", "-fsyntax-only", "-x", "c++",
             f"-I{c_dir}", str(c_dir / source)],
            capture_output=True, text=True, check=False,
        )  # fmt: skip
        assert done.returncode == 0, done.stderr
    try:
        cbatch.compile_library(tmp_path, c_dir, flags=cbatch.FLAGS, openmp=True)
    except Exception as exc:  # noqa: BLE001 - a compiler without OpenMP
        if "omp" not in str(exc):
            raise
        pytest.skip("the C compiler has no OpenMP")
