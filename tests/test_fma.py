"""The FMA form (issue 12, item 3): fused operations explicit in the C, so that the
results do not depend on the compiler's flags; its counts are facts of the emitted
code; it agrees with the independent references; and the paper form is unchanged."""

from __future__ import annotations

import ctypes
import ctypes.util
import functools
import math
import re
import shutil
import subprocess
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pytest

from spatialgen import cbatch
from spatialgen.cost import FMA, PAPER, UNFUSED, fusable_pairs, fusion_pairs
from spatialgen.emit import EmitContext, emit
from spatialgen.emit.base import FLOAT32, FLOAT64
from spatialgen.emit.c import CTarget
from spatialgen.emit.fma import FmaTarget
from spatialgen.emit.unit import Emission, Unit
from spatialgen.errors import UserError
from spatialgen.evaluate import OPERATIONS, evaluate
from spatialgen.fuse import fma_form, fuse, lower_divisions
from spatialgen.ir import Input, Instr, Kernel, Op, Temp
from spatialgen.layouts import Port
from spatialgen.names import check_names
from spatialgen.pipeline import compile_operation, default_operations, references_of
from spatialgen.references import Property
from spatialgen.report import fma_rows, render_report
from spatialgen.samples import sample_inputs
from spatialgen.spec import Scalar, Vec3, load_spec_file
from spatialgen.toolchain import compile_shared
from spatialgen.verify import verify

OPS = default_operations()
CTX = EmitContext("spatialkernels", "paper")
STEM = "spatialkernels_fma"


@functools.cache
def units() -> tuple[Unit, ...]:
    return tuple(Unit(compile_operation(op), compile_operation(op, "paper", FLOAT32).kernel)
                 for op in OPS.values())  # fmt: skip


@functools.cache
def fma_emission() -> Emission:
    return FmaTarget().render(units(), CTX)


@pytest.fixture(scope="module")
def folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("fma")
    for rel, text in fma_emission().files.items():
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_text(text)
    return root


def kernel_of(name: str, precision: str) -> Kernel:
    u = next(u for u in units() if u.name == name)
    return fma_form(u.costed.kernel if precision == FLOAT64 else u.float32)


# ---- the rewrite ---------------------------------------------------------------------------


def test_fuse_takes_exactly_the_pairs_the_fma_convention_counts() -> None:
    """t = a*b read once by an addition or subtraction: one FMA, the sign of a
    subtraction on a negated operand (a free SCALE by -1, or a negated literal)."""
    a, b, c = Input("x", 0), Input("x", 1), Input("x", 2)
    body = (
        Instr(Temp(0), Op.MUL, (a, b)),
        Instr(Temp(1), Op.SUB, (c, Temp(0))),  # c - a*b
        Instr(Temp(2), Op.MUL, (b, 3.0)),
        Instr(Temp(3), Op.SUB, (Temp(2), Temp(1))),  # 3b - t1
        Instr(Temp(4), Op.MUL, (a, c)),  # read twice: stays a multiply
        Instr(Temp(5), Op.ADD, (Temp(4), Temp(4))),
        Instr(Temp(6), Op.ADD, (Temp(5), Temp(3))),
    )
    k = Kernel("k", (Port("x", Vec3),), (Port("out", Scalar),), body, (("out", 0, Temp(6)),))
    assert fusion_pairs(k) == {Temp(1): Temp(0), Temp(3): Temp(2)}
    fused = fuse(k)
    ops = [ins.op for ins in fused.body]
    assert ops.count(Op.FMA) == 2 and fusable_pairs(fused) == 0
    assert Instr(Temp(0), Op.SCALE, (a, -1.0)) in fused.body  # c - a*b = fma(-a, b, c)
    assert any(i.op is Op.FMA and i.args[:2] == (b, 3.0) and i.args[2] != Temp(1)
               for i in fused.body)  # 3b - t1 = fma(b, 3, -t1)  # fmt: skip
    rng = np.random.default_rng(1)
    x3 = {"x": rng.normal(size=(64, 3))}
    np.testing.assert_allclose(evaluate(fused, x3)["out"], evaluate(k, x3)["out"], rtol=1e-14)


@pytest.mark.parametrize("name", list(OPS))
def test_the_fma_form_keeps_the_fma_conventions_count(name: str) -> None:
    """Fusing changes no count under the fma convention (the count is the FMA form's
    instructions) and leaves nothing fusable; under the paper's an fma is a mul and an add."""
    u = next(u for u in units() if u.name == name)
    for lowered in (lower_divisions(u.costed.kernel), lower_divisions(u.float32)):
        fused = fuse(lowered)
        assert FMA.count(fused) == FMA.count(lowered)
        assert fusable_pairs(fused) == 0
        assert sum(i.op is Op.FMA for i in fused.body) == FMA.count(lowered).fma
        assert PAPER.count(fused) == PAPER.count(lowered)
        divisors = [i.args[1] for i in fused.body if i.op is Op.DIV]
        assert len(divisors) == len(set(divisors)), "a divisor divides twice"


def test_compile_under_the_fma_convention_counts_as_the_fma_form() -> None:
    """The FMA form derived from the paper-form kernel costs what a build under
    ``--convention fma`` states."""
    for name in ("ht_normalize", "qv_compose_normalized", "quat_normalize_scaled", "puma_ik"):
        assert FMA.count(kernel_of(name, FLOAT64)) == compile_operation(OPS[name], "fma").counts


# ---- counts are facts of the emitted code --------------------------------------------------

_FUNCTION = re.compile(r"^void (\w+)\([^)]*\)\n\{\n(.*?)^\}", re.MULTILINE | re.DOTALL)
_DEFINE = re.compile(r"^const (?:double|float|int) _t\d+ = (.+);$")
_LITERAL = re.compile(r"^\(?-?\d[\d.]*(?:e[+-]?\d+)?f?\)?$")


def c_functions(text: str) -> dict[str, list[str]]:
    return {name: [s.strip() for s in body.splitlines() if s.strip()]
            for name, body in _FUNCTION.findall(text)}  # fmt: skip


def classify(rhs: str) -> str | None:
    """The fma convention's class of one emitted right-hand side; None if free."""
    if m := re.fullmatch(r"(fmaf?|sqrtf?|sinf?|cosf?|atan2f?|fabsf?|fmaxf?|fminf?|copysignf?)"
                         r"\(.*\)", rhs):  # fmt: skip
        fn = m.group(1).removesuffix("f") if m.group(1) != "fmaf" else "fma"
        return {"fma": "fma", "sqrt": "sqrt", "sin": "trig", "cos": "trig",
                "atan2": "trig"}.get(fn, "cmp")  # fmt: skip
    if re.fullmatch(r"-\S+", rhs):
        return None
    if " ? " in rhs:
        return "cmp"
    a, op, b = rhs.split(" ")
    if op == "*":
        one = {"1.0", "(-1.0)", "1.0f", "(-1.0f)"}
        return None if a in one or b in one else "mul"
    return {"+": "add", "-": "add", "/": "div"}.get(op, "cmp")


def text_counts(statements: Sequence[str]) -> dict[str, int]:
    counts = dict.fromkeys(FMA.count(kernel_of("ht_apply", FLOAT64)).as_dict(), 0)
    for s in statements:
        if m := _DEFINE.match(s):
            kind = classify(m.group(1))
            if kind:
                counts[kind] += 1
    return counts


def test_the_emitted_counts_are_the_kernels_counts() -> None:
    """In every function of the FMA form, the fma() calls are the fma convention's fma
    count, the divisions its div count, and so on for every class; the header states them."""
    text = fma_emission().files[f"c/{STEM}.c"]
    header = fma_emission().files[f"c/{STEM}.h"]
    funcs = c_functions(text)
    assert len(funcs) == 4 * len(OPS) == len(fma_emission().entries)
    for e in fma_emission().entries:
        k = kernel_of(e.kernel, e.precision)
        counts = FMA.count(k).as_dict()
        u = next(u for u in units() if u.name == e.kernel)
        paper = u.costed.kernel if e.precision == FLOAT64 else u.float32
        assert counts == FMA.count(lower_divisions(paper)).as_dict(), e.symbol
        statements = funcs[e.symbol]
        fn = "fmaf(" if e.precision == FLOAT32 else "fma("
        assert sum(s.count(fn) for s in statements) == counts["fma"], e.symbol
        assert sum(" / " in s for s in statements) == counts["div"], e.symbol
        assert text_counts(statements) == counts, e.symbol
        stated = re.search(rf"Cost of the FMA form[^:]*: ([^;]+);[^/]*?\*/\nvoid {e.symbol}\(",
                           header)  # fmt: skip
        assert stated and stated.group(1) == FMA.count(k).summary(), e.symbol


# ---- agreement: the references, and the IR's interpreter bit for bit ----------------------


def test_every_fma_function_agrees_with_the_reference(folder: Path) -> None:
    """The verification stage's check, on the FMA form alone: float64 within 1e-12,
    float32 within 2e-5 (relative to max(1, |reference|))."""
    entries = fma_emission().entries
    lines = verify(folder, entries, OPS, references_of(list(OPS.values())), "spatialkernels",
                   300, 3)  # fmt: skip
    assert len(lines) == len(OPS)
    assert all("c batch_fma, c fma" in line for line in lines), lines


def inputs_of(name: str, n: int, seed: int = 5) -> dict[str, np.ndarray]:
    op = OPS[name]
    ref = references_of([op])[name]
    if isinstance(ref, Property):
        return ref.sample(n, np.random.default_rng(seed))
    return sample_inputs(op, n, seed=seed)


def run_batch(lib: ctypes.CDLL, symbol: str, name: str, precision: str,
              inputs: dict[str, np.ndarray]) -> list[np.ndarray]:  # fmt: skip
    op = OPS[name]
    dtype = np.float32 if precision == FLOAT32 else np.float64
    real = ctypes.c_float if precision == FLOAT32 else ctypes.c_double
    ins = [np.ascontiguousarray(inputs[p.name], dtype=dtype) for p in op.inputs]
    n = len(ins[0])
    outs = [np.zeros((n, p.layout.size), dtype) for p in op.outputs]
    fn = getattr(lib, symbol)
    fn.argtypes = [ctypes.c_ssize_t] + [ctypes.POINTER(real), ctypes.c_ssize_t] * (
        len(ins) + len(outs))  # fmt: skip
    fn.restype = None
    args: list[object] = [n]
    for a in (*ins, *outs):
        args += [a.ctypes.data_as(ctypes.POINTER(real)), a.shape[1]]
    fn(*args)
    return outs


def compiled(folder: Path, flags: Sequence[str], tag: str) -> ctypes.CDLL:
    out = folder / f"lib-{tag}"
    return ctypes.CDLL(str(compile_shared([folder / "c" / f"{STEM}.c"], out, "fma",
                                          (*flags, "-shared", "-fPIC"))))  # fmt: skip


@functools.cache
def exact_kernels() -> list[str]:
    """The kernels whose every operation is correctly rounded (IEEE basic operations,
    sqrt, fma) or exact: libm's trig functions are not numpy's."""
    trig = (Op.SIN, Op.COS, Op.ATAN2)
    return [u.name for u in units() if not any(i.op in trig for i in u.costed.kernel.body)]


def test_the_c_is_the_interpreters_fma_form_bit_for_bit(folder: Path) -> None:
    """The IR interpreter computes FMA exactly (rationals, rounded once); the emitted
    batch functions give the same bits, in double and float."""
    lib = compiled(folder, ("-std=c99", "-O2"), "interp")
    for name in exact_kernels():
        for precision in (FLOAT64, FLOAT32):
            dtype = np.float32 if precision == FLOAT32 else np.float64
            inputs = {k: v.astype(dtype) for k, v in inputs_of(name, 60).items()}
            want = evaluate(kernel_of(name, precision), inputs, dtype)
            symbol = f"spatialkernels_{name}_batch_fma{'_f32' if precision == FLOAT32 else ''}"
            got = run_batch(lib, symbol, name, precision, inputs)
            for p, g in zip(OPS[name].outputs, got, strict=True):
                np.testing.assert_array_equal(g, want[p.name], err_msg=f"{symbol} {p.name}")


# ---- flag independence --------------------------------------------------------------------

FLAG_SETS = {
    "O2-x86-64": ("-std=c99", "-O2", "-march=x86-64"),  # no FMA instructions: libm's fma
    "O3-native": ("-std=c99", "-O3", "-march=native"),
    "O3-native-contract-off": ("-std=c99", "-O3", "-march=native", "-ffp-contract=off"),
    "gnu-O3-native-contract-off": ("-std=gnu99", "-O3", "-march=native", "-ffp-contract=off"),
    "O0": ("-std=c99", "-O0"),
    "project": tuple(f for f in cbatch.FLAGS if f not in ("-shared", "-fPIC")),
}


def test_the_results_do_not_depend_on_the_flags(folder: Path) -> None:
    """Every batch function of the FMA form, in double and float, gives the same bits
    under each set of flags: with and without FMA hardware, -O0 to -O3, contraction
    off or at the ISO default."""
    libs = {tag: compiled(folder, flags, tag) for tag, flags in FLAG_SETS.items()}
    for name in OPS:
        sample = inputs_of(name, 400)
        for precision in (FLOAT64, FLOAT32):
            dtype = np.float32 if precision == FLOAT32 else np.float64
            inputs = {k: v.astype(dtype) for k, v in sample.items()}
            symbol = f"spatialkernels_{name}_batch_fma{'_f32' if precision == FLOAT32 else ''}"
            results = {tag: run_batch(lib, symbol, name, precision, inputs)
                       for tag, lib in libs.items()}  # fmt: skip
            first = results["O2-x86-64"]
            for tag, got in results.items():
                for a, b in zip(first, got, strict=True):
                    assert a.tobytes() == b.tobytes(), f"{symbol}: {tag} differs from -O2"


def test_both_routes_to_fma_are_exercised(folder: Path) -> None:
    """-march=x86-64 calls libm's fma; -march=native (where the CPU has FMA) issues
    the instruction: the flag test above compares the two."""
    objdump = shutil.which("objdump")
    if objdump is None:
        pytest.skip("no objdump")
    compiled(folder, FLAG_SETS["O2-x86-64"], "route-a")
    plain = subprocess.run([objdump, "-d", str(folder / "lib-route-a" / "libfma.so")],
                           capture_output=True, text=True, check=True).stdout  # fmt: skip
    assert re.search(r"call.*<fma(@plt)?>", plain) and "vfmadd" not in plain
    if "fma" in Path("/proc/cpuinfo").read_text().split():
        compiled(folder, FLAG_SETS["O3-native"], "route-b")
        native = subprocess.run([objdump, "-d", str(folder / "lib-route-b" / "libfma.so")],
                                capture_output=True, text=True, check=True).stdout  # fmt: skip
        assert "vfmadd" in native


@pytest.mark.parametrize("language", ["c99", "c++17"])
def test_the_fma_sources_compile_strictly(folder: Path, language: str, tmp_path: Path) -> None:
    compiler = shutil.which("g++" if language == "c++17" else "cc")
    if compiler is None:  # pragma: no cover - CI has both
        pytest.skip(f"no compiler for {language}")
    lang = ["-x", "c++"] if language == "c++17" else []
    flags = [f"-std={language}", "-Wall", "-Wextra", "-Wpedantic", "-Werror", "-c", *lang]
    done = subprocess.run([compiler, *flags, str(folder / "c" / f"{STEM}.c"),
                           "-o", str(tmp_path / "x.o")], capture_output=True, text=True,
                          check=False)  # fmt: skip
    assert done.returncode == 0, done.stderr


# ---- the exact fma of the interpreter -----------------------------------------------------


def test_the_interpreters_fma_is_libms() -> None:
    """Against C's fma and fmaf, on values whose product's rounding error matters and
    on the float32 cases that rounding twice (through double) gets wrong."""
    libm = ctypes.CDLL(ctypes.util.find_library("m"))
    libm.fma.argtypes = [ctypes.c_double] * 3
    libm.fma.restype = ctypes.c_double
    libm.fmaf.argtypes = [ctypes.c_float] * 3
    libm.fmaf.restype = ctypes.c_float
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(2, 2000))
    c = -(a * b) * (1 + rng.choice([0, 1e-16, -1e-16, 2e-16], size=2000))
    special = np.array([0.0, -0.0, math.inf, -math.inf, math.nan, 1e308, -1e308, 5e-324])
    a = np.concatenate([a, np.repeat(special, 64)])
    b = np.concatenate([b, np.tile(special, 64)])
    c = np.concatenate([c, np.tile(np.repeat(special, 8), 8)])
    got = OPERATIONS[Op.FMA](a, b, c)
    want = np.array([libm.fma(*v) for v in zip(a, b, c, strict=True)])
    np.testing.assert_array_equal(got, want)
    # float32: a*b + c with c far below a*b's last bit, where double rounding ties wrong
    a32 = np.float32(1 + 2.0**-23) * np.ones(4, np.float32)
    b32 = np.float32(1 + 2.0**-1) * np.ones(4, np.float32)
    c32 = np.array([2.0**-50, -(2.0**-50), 2.0**-80, -(2.0**-80)], np.float32)
    naive = (a32.astype(np.float64) * b32 + c32).astype(np.float32)  # through double
    assert naive[3] != libm.fmaf(a32[3], b32[3], c32[3])  # just below a tie: rounded twice wrong
    f = rng.normal(size=(3, 2000)).astype(np.float32)
    for x, y, z in ((a32, b32, c32), (f[0], f[1], f[2]), (f[0], f[1], -(f[0] * f[1]))):
        got32 = OPERATIONS[Op.FMA](x, y, z)
        assert got32.dtype == np.float32
        want32 = np.array([libm.fmaf(*v) for v in zip(x, y, z, strict=True)], np.float32)
        np.testing.assert_array_equal(got32, want32)


# ---- the paper form is unchanged, the report counts both, names -------------------------


def test_the_paper_form_is_the_c_targets_alone() -> None:
    """The build's C files are the paper-form target's, byte for byte, plus the two
    FMA-form files; the paper form calls no fma."""
    alone = CTarget().render(units(), CTX)
    both = emit(units(), CTX, ("c",))
    extra = set(both.files) - set(alone.files)
    assert extra == {f"c/{STEM}.c", f"c/{STEM}.h"}
    assert all(both.files[p] == text for p, text in alone.files.items())
    assert not any(re.search(r"\bfmaf?\(", text) for text in alone.files.values())


def test_the_report_counts_both_forms() -> None:
    kernels = {u.name: u.costed for u in units()}
    rows = {r.kernel: r for r in fma_rows(kernels)}
    assert set(rows) == set(OPS)
    r = rows["ht_apply"]
    assert (r.paper.mul, r.paper.add) == (15, 12)
    assert (r.fused.fma, r.fused.mul, r.fused.add) == (12, 3, 0)
    assert r.unfused == UNFUSED.count(kernels["ht_apply"].kernel)
    from spatialgen.pipeline import paper_diff

    text = render_report(paper_diff(kernels))
    assert "## Beyond the paper: the FMA form" in text
    row = "| `ht_apply` | 15 mul, 12 add | 15 | 12 | 0 | 0 | 27 | 12 | 3 | 0 | 0 | 0 | 15 | - |"
    assert row in text


def test_an_operation_named_like_an_fma_form_is_refused(tmp_path: Path) -> None:
    spec = tmp_path / "ops.py"
    spec.write_text('''
import numpy as np
from spatialgen.spec import Vec3, operation

@operation(reference=lambda a: a)
def neg(a: Vec3) -> Vec3:
    return a

@operation(reference=lambda a: a)
def neg_fma(a: Vec3) -> Vec3:
    return a
''')
    with pytest.raises(UserError, match="neg_fma"):
        check_names(load_spec_file(spec), "spatialkernels")
