"""SIMD across elements in the C batch kernels: the ``_soa`` forms (operands
component-major) and the blocked ``_batch`` loops.

The C is emitted afresh from the kernels (not read from the committed
``generated/``), so that these tests check the emitter at hand:

* the text: every ``_soa`` loop and every block loop is the scalar body, statement
  for statement, with only the addressing of the operands changed;
* the vectorization, machine-independent: the batch file compiled by GCC for
  explicit targets (AVX2, AVX-512) reports the loop of every ``_soa`` function and
  the block loop of every blocked ``_batch`` vectorized, except the kernels
  :func:`~spatialgen.emit.batch.blocked` leaves out (their ``_soa`` at full vector
  width, in packed instructions in its disassembly), and no FMA anywhere;
* the transposed path of ``_batch`` (contiguous operands, AVX): compiled for AVX2
  in packed arithmetic with no call, left out for AVX-512;
* the results: ``_soa`` and ``_batch`` bit for bit the scalar C kernel on every
  element, for every kernel in float64 and float32, for batch sizes around the
  block size, with contiguous, strided and broadcast (stride 0) operands, with the
  transposed path (where the machine has AVX) and without it.
"""

from __future__ import annotations

import bisect
import ctypes
import platform
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from spatialgen import cbatch
from spatialgen.cost import costed
from spatialgen.emit.base import FLOAT32, FLOAT64, EmitContext
from spatialgen.emit.batch import BLOCK, blocked, conversions, transposed
from spatialgen.emit.c import CTarget
from spatialgen.emit.unit import Unit
from spatialgen.ir import Kernel
from spatialgen.pipeline import compile_operation, default_operations
from spatialgen.samples import sample_inputs
from spatialgen.verify import TOLERANCES, relative_error

OPS = default_operations()
# (kernel, input) whose batch converts that input first when it is broadcast: from n on
ROUTED = {(c.kernel, c.port): c.from_n for c in conversions(
    {name: compile_operation(op).kernel for name, op in OPS.items()}).values()}  # fmt: skip
PREFIX = "spatialkernels_"
PRECISIONS = [(FLOAT64, "", np.float64), (FLOAT32, "_f32", np.float32)]
# compiler flags of the vectorization reports, by target: the shipped flags' options
# that decide what vectorizes (cbatch.FLAGS), an explicit target for -march=native
TARGETS = {
    "avx2": ("-march=x86-64-v3",),
    "avx512": ("-march=skylake-avx512", "-mprefer-vector-width=512"),
}
VECTOR_BYTES = {"avx2": 32, "avx512": 64}
X86_64 = platform.machine().lower() in ("x86_64", "amd64")


@pytest.fixture(scope="module")
def emitted(kernels: dict[str, tuple[Kernel, Kernel]], tmp_path_factory: pytest.TempPathFactory):  # noqa: ANN201
    """The C target's files for every operation, in a temporary folder, and its entries."""
    units = [Unit(costed(k64), k32) for k64, k32 in kernels.values()]
    emission = CTarget().render(units, EmitContext("spatialkernels", "paper"))
    root = tmp_path_factory.mktemp("simd")
    for path, text in emission.files.items():
        (root / path).parent.mkdir(parents=True, exist_ok=True)
        (root / path).write_text(text)
    return root / "c", emission.entries


@pytest.fixture(scope="module")
def c_dir(emitted) -> Path:  # noqa: ANN001
    return emitted[0]


_FUNCTION = re.compile(r"^(?:static )?void (\w+)\([^)]*\)\n\{\n(.*?)\n\}$", re.M | re.S)


def _functions(source: Path) -> dict[str, list[str]]:
    return {name: [line.strip() for line in body.splitlines()]
            for name, body in _FUNCTION.findall(source.read_text())}  # fmt: skip


def _loop(lines: list[str], head: str) -> list[str]:
    """The statements of the first loop whose line starts with ``head`` (one level)."""
    start = next(i for i, line in enumerate(lines) if line.startswith(head))
    end = next(i for i in range(start + 1, len(lines)) if lines[i] == "}")
    return lines[start + 1 : end]


# ---- the entries and the text ------------------------------------------------------------------


def test_every_kernel_has_soa_forms_recorded(emitted) -> None:  # noqa: ANN001
    _, entries = emitted
    soa = {(e.kernel, e.precision): e for e in entries if e.form == "soa"}
    for name in OPS:
        for precision, tail, _ in PRECISIONS:
            e = soa[name, precision]
            assert (e.target, e.symbol, e.path) == (
                "c", f"{PREFIX}{name}_soa{tail}", "c/spatialkernels_batch.c"), e  # fmt: skip


@pytest.mark.parametrize(("precision", "tail", "dtype"), PRECISIONS, ids=["f64", "f32"])
def test_soa_and_block_loops_are_the_scalar_body(
    c_dir: Path, kernels, precision: str, tail: str, dtype: type,  # noqa: ANN001
) -> None:  # fmt: skip
    """The same statements in the same order as the scalar kernel, only each operand's
    component read or written where the layout puts it (and ``&&`` as ``&``)."""
    funcs = _functions(c_dir / "spatialkernels.c")
    funcs.update(_functions(c_dir / "spatialkernels_batch.c"))
    block = BLOCK[precision]
    for name in OPS:
        k = kernels[name][precision == FLOAT32]
        scalar = [s.replace(" && ", " & ") for s in funcs[f"{PREFIX}{name}{tail}"]
                  if not s.startswith("(void)")]  # fmt: skip
        soa = _loop(funcs[f"{PREFIX}{name}_soa{tail}"], "for (size_t i = 0; i < n; ++i)")
        soa = [re.sub(r"\b(\w+)\[(?:(\d+) \* n \+ )?i\]", lambda m: f"{m[1]}[{m[2] or 0}]", s)
               for s in soa]  # fmt: skip
        assert soa == scalar, name
        helper = f"{PREFIX}{name}_batch{tail}_blocks"
        public = funcs[f"{PREFIX}{name}_batch{tail}"]
        if not blocked(k):
            assert helper not in funcs and not any("% " in s for s in public), name
            continue
        assert f"{helper}(n, " in "".join(public), name
        loop = _loop(funcs[helper], f"for (ptrdiff_t j = 0; j < {block}; ++j)")
        loop = [re.sub(rf"\b(\w+)_base\[\(b \* {block} \+ j\) \* \1_stride(?: \+ (\d+))?\]",
                       lambda m: f"{m[1]}[{m[2] or 0}]", s) for s in loop]  # fmt: skip
        loop = [re.sub(r"\b(\w+)\[(\d+)\]\[j\]", r"\1[\2]", s) for s in loop]
        assert loop == scalar, name


# ---- vectorization: GCC's reports and the disassembly ------------------------------------------


def _gcc() -> str:
    gcc = shutil.which("gcc")
    if not X86_64 or gcc is None:
        pytest.skip("the vectorization reports are read for GCC on x86-64")
    return gcc


def _compile(c_dir: Path, out: Path, target: str) -> str:
    """Compile the batch file for ``target``; GCC's report of the loops it vectorized."""
    shipped = [f for f in cbatch.FLAGS if f not in ("-march=native", "-shared", "-fPIC")]
    # each file-local loop function its own symbol in the disassembly, not inlined
    # (the helpers declared inline still are)
    keep = ("-fno-inline-functions-called-once", "-fno-inline-small-functions",
            "-fno-inline-functions")  # fmt: skip
    cmd = [_gcc(), *shipped, *TARGETS[target], *keep, "-fopt-info-vec-optimized", "-c",
           "-I", str(c_dir), str(c_dir / "spatialkernels_batch.c"), "-o", str(out)]  # fmt: skip
    done = subprocess.run(cmd, capture_output=True, text=True, check=False)
    assert done.returncode == 0, done.stderr
    return done.stderr


def _vectorized(source: Path, report: str) -> dict[str, dict[int, int]]:
    """By function, the lines (counted from its ``void`` line) of the loops GCC
    vectorized, with the widest vector in bytes."""
    lines = source.read_text().splitlines()
    starts = [(i + 1, m[1]) for i, line in enumerate(lines)
              if (m := re.match(r"^(?:static )?void (\w+)\(", line))]  # fmt: skip
    firsts = [s for s, _ in starts]
    found: dict[str, dict[int, int]] = {}
    for m in re.finditer(r":(\d+):\d+: optimized: loop vectorized using (\d+) byte", report):
        line = int(m[1])
        start, name = starts[bisect.bisect_right(firsts, line) - 1]
        loops = found.setdefault(name, {})
        loops[line - start] = max(loops.get(line - start, 0), int(m[2]))
    return found


def _line_of(c_dir: Path, function: str, head: str) -> int:
    """The line (from the function's ``void`` line) of its first loop starting ``head``."""
    lines = (c_dir / "spatialkernels_batch.c").read_text().splitlines()
    start = next(
        i for i, line in enumerate(lines) if re.match(rf"^(static )?void {function}\(", line)
    )
    return next(i for i in range(start, len(lines)) if lines[i].strip().startswith(head)) - start


@pytest.mark.parametrize("target", list(TARGETS))
def test_soa_and_block_loops_vectorize_without_fma(
    c_dir: Path, kernels, target: str, tmp_path: Path,  # noqa: ANN001
) -> None:  # fmt: skip
    obj = tmp_path / "batch.o"
    found = _vectorized(c_dir / "spatialkernels_batch.c", _compile(c_dir, obj, target))
    disassembly = subprocess.run(["objdump", "-d", "--no-show-raw-insn", str(obj)],
                                 capture_output=True, text=True, check=True).stdout  # fmt: skip
    bodies = dict(re.findall(r"^[0-9a-f]+ <(\w+)>:\n(.*?)(?=\n\n|\Z)", disassembly, re.M | re.S))
    register = {"avx2": "ymm", "avx512": "zmm"}[target]
    missing = []
    for name in OPS:
        for precision, tail, _ in PRECISIONS:
            if not blocked(kernels[name][precision == FLOAT32]):
                continue
            soa = f"{PREFIX}{name}_soa{tail}"
            line = _line_of(c_dir, soa, "for (size_t")
            if found.get(soa, {}).get(line, 0) < VECTOR_BYTES[target]:
                missing.append(soa)
            packed = rf"\tv\w+p{'s' if tail else 'd'}\s.*%{register}"
            if not re.search(packed, bodies.get(soa, "")):
                missing.append(f"{soa} (no packed instruction on {register})")
            # the loop over a block, or (its few iterations unrolled first, as
            # quat_normalize's are on AVX2) the loop over the blocks
            helper = f"{PREFIX}{name}_batch{tail}_blocks"
            loops = {_line_of(c_dir, helper, f"for (ptrdiff_t {x}") for x in "jb"}
            if not loops & set(found.get(helper, {})):
                missing.append(helper)
            # the transposed path: AVX2 only, packed arithmetic, no call
            helper = f"{PREFIX}{name}_batch{tail}_transposed"
            if not transposed(kernels[name][precision == FLOAT32]):
                continue
            if target == "avx512":  # left out: the blocked loops use the wider vectors
                if helper in bodies:
                    missing.append(f"{helper} (compiled for AVX-512)")
                continue
            arithmetic = rf"\tv(?:mul|add|sub)p{'s' if tail else 'd'}\s.*%ymm"
            if not re.search(arithmetic, bodies.get(helper, "")):
                missing.append(f"{helper} (no packed arithmetic on ymm)")
            elif re.search(r"\tcall", bodies[helper]):
                missing.append(f"{helper} (calls a function)")
    assert not missing, f"not vectorized for {target}: {', '.join(missing)}"
    fused = re.findall(r"\tv(?:fn?m(?:add|sub)\w*)\s", disassembly)
    assert not fused, f"FMA instructions in the batch code: {sorted(set(fused))}"


# ---- the results: bit for bit the scalar kernel --------------------------------------------------


# the batch file compiled as shipped (on an AVX machine: the transposed path for
# contiguous operands) and with the transposed path left out (the blocked loops alone)
PATHS = {"as shipped": (), "blocked only": ("-DSPATIALKERNELS_TRANSPOSE=0",)}


@pytest.fixture(scope="module", params=list(PATHS))
def lib(c_dir: Path, request: pytest.FixtureRequest) -> ctypes.CDLL:
    flags = (*cbatch.FLAGS, *PATHS[request.param])
    return cbatch.load(source_dir=c_dir, flags=flags).cdll


def _inputs(name: str, n: int, dtype: type) -> list[np.ndarray]:
    x = sample_inputs(OPS[name], max(n, 1), seed=n + len(name))
    if "k" in x:  # the axis of *_from_axis_angle must be a unit vector
        x["k"] /= np.linalg.norm(x["k"], axis=1, keepdims=True)
    return [x[p.name][:n].astype(dtype) for p in OPS[name].inputs]


def _pointer(a: np.ndarray) -> ctypes.c_void_p:
    return ctypes.c_void_p(a.ctypes.data)


def _scalar(lib: ctypes.CDLL, name: str, tail: str, ins: list[np.ndarray]) -> list[np.ndarray]:
    """The scalar C kernel on each element (rows of ``ins``)."""
    op = OPS[name]
    fn = getattr(lib, f"{PREFIX}{name}{tail}")
    fn.restype = None
    n, dtype = len(ins[0]), ins[0].dtype
    outs = [np.full((n, p.layout.size), np.nan, dtype) for p in op.outputs]
    for i in range(n):
        fn(*[_pointer(a[i]) for a in (*ins, *outs)])
    return outs


def _soa(lib: ctypes.CDLL, name: str, tail: str, ins: list[np.ndarray]) -> list[np.ndarray]:
    fn = getattr(lib, f"{PREFIX}{name}_soa{tail}")
    fn.restype = None
    n, dtype = len(ins[0]), ins[0].dtype
    soa = [np.ascontiguousarray(a.T) for a in ins]
    outs = [np.full((p.layout.size, n), np.nan, dtype) for p in OPS[name].outputs]
    fn(ctypes.c_size_t(n), *[_pointer(a) for a in (*soa, *outs)])
    return [o.T for o in outs]


def _batch(lib: ctypes.CDLL, name: str, tail: str, n: int, ins: list[np.ndarray],
           strides: list[int], pad: int) -> list[np.ndarray]:  # fmt: skip
    """``_batch`` on ``n`` elements, input j at ``ins[j]`` with ``strides[j]``, the outputs
    ``pad`` values apart beyond their size."""
    fn = getattr(lib, f"{PREFIX}{name}_batch{tail}")
    fn.restype = None
    dtype = ins[0].dtype
    outs = [np.full((n, p.layout.size + pad), np.nan, dtype) for p in OPS[name].outputs]
    args: list[object] = [ctypes.c_ssize_t(n)]
    for a, s in zip([*ins, *outs], [*strides, *(o.shape[1] for o in outs)], strict=True):
        args += [_pointer(a), ctypes.c_ssize_t(s)]
    fn(*args)
    return [o[:, : o.shape[1] - pad] for o in outs]


def _same(got: list[np.ndarray], want: list[np.ndarray]) -> bool:
    return all(np.array_equal(g, w, equal_nan=True) for g, w in zip(got, want, strict=True))


@pytest.mark.parametrize(("precision", "tail", "dtype"), PRECISIONS, ids=["f64", "f32"])
@pytest.mark.parametrize("name", list(OPS))
def test_soa_and_blocked_batch_are_the_scalar_kernel_bit_for_bit(
    lib: ctypes.CDLL, name: str, precision: str, tail: str, dtype: type
) -> None:
    b = BLOCK[precision]
    op = OPS[name]
    for n in (0, 1, b - 1, b, b + 1, 3 * b + 5):
        ins = _inputs(name, n, dtype)
        want = _scalar(lib, name, tail, ins)
        assert _same(_soa(lib, name, tail, ins), want), (name, n, "soa")
        sizes = [p.layout.size for p in op.inputs]
        assert _same(_batch(lib, name, tail, n, ins, sizes, 0), want), (name, n, "contiguous")
        # strided: two values between elements, outputs too
        wide = [np.pad(a, ((0, 0), (0, 2)), constant_values=np.nan) for a in ins]
        got = _batch(lib, name, tail, n, wide, [s + 2 for s in sizes], 2)
        assert _same(got, want), (name, n, "strided")
        # reversed: a negative stride, from the last element
        back = [np.ascontiguousarray(a[::-1]) for a in ins]
        ends = [a[-1:] if n else a for a in back]
        assert _same(_batch(lib, name, tail, n, ends, [-s for s in sizes], 0), want), (name, n)
        if n == 0:
            continue
        for j, p in enumerate(op.inputs):  # one input broadcast (stride 0)
            one = [np.ascontiguousarray(np.broadcast_to(a[:1], a.shape)) if i == j else a
                   for i, a in enumerate(ins)]  # fmt: skip
            want_one = _scalar(lib, name, tail, one)
            given = [a[:1] if i == j else a for i, a in enumerate(ins)]
            strides = [0 if i == j else s for i, s in enumerate(sizes)]
            got = _batch(lib, name, tail, n, given, strides, 0)
            if (name, p.name) in ROUTED and n >= ROUTED[name, p.name]:
                # converted first (tests/test_broadcast.py checks the route's bits)
                tol = TOLERANCES[precision]
                assert all(relative_error(g, w.astype(np.float64)) <= tol
                           for g, w in zip(got, want_one, strict=True)), (name, n, p.name)
                continue
            assert _same(got, want_one), (name, n, p.name, "broadcast")


def test_batch_into_an_output_off_a_16_byte_boundary(lib: ctypes.CDLL) -> None:
    """Contiguous operands, the output 8 (4) bytes off a 16-byte boundary: the
    transposed path's unaligned loads and stores give the scalar kernel's bits."""
    for name, tail, dtype in (("qv_compose", "", np.float64), ("ht_apply", "_f32", np.float32)):
        n, size = 29, OPS[name].outputs[0].layout.size
        ins = _inputs(name, n, dtype)
        (want,) = _scalar(lib, name, tail, ins)
        raw = np.full(n * size + 4, np.nan, dtype)
        skip = next(k for k in range(4) if raw[k:].ctypes.data % 16)
        out = raw[skip : skip + n * size].reshape(n, size)
        fn = getattr(lib, f"{PREFIX}{name}_batch{tail}")
        fn.restype = None
        args: list[object] = [ctypes.c_ssize_t(n)]
        for a in (*ins, out):
            args += [_pointer(a), ctypes.c_ssize_t(a.shape[1])]
        fn(*args)
        assert np.array_equal(out, want), name


def test_python_soa_call_path(c_dir: Path) -> None:
    """``CBatchKernel.soa``: (size, n) arrays through the C ``_soa`` function, the
    results those of the AoS call; bad layouts named."""
    lib = cbatch.load(source_dir=c_dir)
    for name, dtype in (("ht_apply", np.float64), ("qv_compose_f32", np.float32)):
        k = lib.kernels[name]
        ins = [a.astype(dtype) for a in _inputs(k.op.name, 29, np.float64)]
        want = k(*ins)
        got = k.soa(*[np.ascontiguousarray(a.T) for a in ins])
        assert np.array_equal(got.T, want), name
        out = np.full(got.shape, np.nan, dtype)
        assert k.soa(*[np.ascontiguousarray(a.T) for a in ins], out=out) is out
        assert np.array_equal(out, got), name
        with pytest.raises(ValueError, match="C-contiguous"):
            k.soa(*[a.T for a in ins])  # transposed views: not C-contiguous


def test_batch_file_compiles_with_clang_under_werror(c_dir: Path, tmp_path: Path) -> None:
    """The shipped flags (-Werror among them) with Clang: no pragma asks it to vectorize
    a loop it cannot (it warned on the soa loops that call atan2), and the transposed
    path's vector arithmetic is Clang's too."""
    clang = shutil.which("clang")
    if clang is None:
        pytest.skip("no clang on this machine")
    flags = [f for f in cbatch.FLAGS if f not in ("-shared", "-fPIC")]
    for openmp in ((), ("-fopenmp",)):
        cmd = [clang, *flags, *openmp, "-c", "-I", str(c_dir),
               str(c_dir / "spatialkernels_batch.c"), "-o", str(tmp_path / "batch.o")]  # fmt: skip
        done = subprocess.run(cmd, capture_output=True, text=True, check=False)
        assert done.returncode == 0, done.stderr[-2000:]
