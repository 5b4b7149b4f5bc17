"""The cost model that predicts (``spatialgen/bench/predict.py``): loops read off
GCC's assembly and counted by an instrumented copy, llvm-mca's output parsed, a
real kernel's predicted cycles, and the HT/QV table with and without them.
Skipped only where gcc (or cc) or llvm-mca is absent."""

from __future__ import annotations

import ctypes
import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from spatialgen import toolchain
from spatialgen.bench import command, predict
from spatialgen.bench.measure import Figure, Row
from spatialgen.bench.subject import catalogue
from spatialgen.bench.tables import PAIRS, fit, htqv_markdown, paper_ratio
from spatialgen.pipeline import default_operations

OPS = default_operations()
needs_cc = pytest.mark.skipif(
    shutil.which("gcc") is None and shutil.which("cc") is None, reason="no C compiler"
)
needs_mca = pytest.mark.skipif(predict.llvm_mca() is None, reason="llvm-mca is not installed")

# A loop GCC cannot vectorize (a recurrence, and no contraction under -std=c99),
# which it versions on the strides: two loops, one of them run once per element.
SCAN_C = """\
#include <stddef.h>
void sg_scan(ptrdiff_t n, const double *x, ptrdiff_t x_stride, double *out, ptrdiff_t out_stride);
void sg_scan(ptrdiff_t n, const double *x, ptrdiff_t x_stride, double *out, ptrdiff_t out_stride)
{
    double s = 0.0;
    for (ptrdiff_t i = 0; i < n; ++i) {
        s = s * x[i * x_stride] + 1.0;
        out[i * out_stride] = s;
    }
}
"""

# Hand-made assembly: .L3 nested in .L2; a backward jmp (no loop); a range with a ret (no loop).
NESTED_ASM = """\
\t.type\tf, @function
f:
\txorl\t%eax, %eax
.L2:
\tvaddsd\t%xmm0, %xmm1, %xmm1
.L3:
\tvmulsd\t%xmm2, %xmm2, %xmm2
\tdecq\t%rcx
\tjne\t.L3
\tdecq\t%rdx
\tjne\t.L2
.L4:
\tret
.L5:
\tjmp\t.L4
.L6:
\tret
\tjne\t.L6
\t.size\tf, .-f
"""


def test_loops_nest_and_exclude_their_inner_loops() -> None:
    (lines,) = predict.functions(NESTED_ASM).values()
    inner, outer = predict.find_loops("f", lines)
    assert (inner.header, outer.header) == (".L3", ".L2")
    assert inner.body == ("vmulsd\t%xmm2, %xmm2, %xmm2", "decq\t%rcx", "jne\t.L3")
    assert outer.body == ("vaddsd\t%xmm0, %xmm1, %xmm1", "decq\t%rdx", "jne\t.L2")


@needs_cc
def test_a_known_loop_is_found_and_counted(tmp_path: Path) -> None:
    """The compiled loops are found; the instrumented copy counts one iteration per
    element of the loop the strides select, none of the other, and computes what
    the C computes."""
    source = tmp_path / "scan.c"
    source.write_text(SCAN_C)
    asm = predict.compile_assembly(source, tmp_path / "scan.s")
    loops = predict.find_loops("sg_scan", predict.functions(asm)["sg_scan"])
    assert len(loops) == 2
    for loop in loops:
        mnemonics = [line.split()[0] for line in loop.body]
        assert "vmulsd" in mnemonics and "vaddsd" in mnemonics
        assert mnemonics[-1].startswith("j") and mnemonics[-1] != "jmp"
        pressure = predict.port_pressure(loop.body, predict.ICE_LAKE)
        assert pressure.cycles > 0 and pressure.packed == 0.0
    (tmp_path / "counted.s").write_text(predict.instrument(asm, loops))
    flags = ["-shared", "-fPIC"]
    lib = ctypes.CDLL(str(toolchain.compile_shared([tmp_path / "counted.s"], tmp_path, "c", flags)))
    n = 37
    runs = []
    for stride in (1, 2):
        x, out = np.linspace(0.5, 1.5, n * stride), np.empty(n * stride)
        args = [n, x.ctypes.data, stride, out.ctypes.data, stride]
        runs.append(predict.count_iterations(lib, 2, "sg_scan", args))
        s, want = 0.0, []
        for v in x[::stride]:
            s = s * v + 1.0
            want.append(s)
        assert out[::stride].tolist() == want
    assert sorted(runs[0]) == [0, n] and sorted(runs[1]) == [0, n] and runs[0] != runs[1]


def test_mca_json_is_parsed() -> None:
    summary = {"Iterations": 200, "TotalCycles": 1003, "BlockRThroughput": 5}
    text = json.dumps({"CodeRegions": [{"SummaryView": summary}],
                       "TargetInfo": {"CPUName": "rocketlake"}})  # fmt: skip
    assert predict.parse_mca(text) == (1003 / 200, "rocketlake")
    with pytest.raises(predict.PredictionError, match="not understood"):
        predict.parse_mca("Iterations: 100")


@needs_mca
def test_mca_runs_on_a_body() -> None:
    mca = predict.llvm_mca()
    assert mca is not None
    body = ["vmulsd\t%xmm1, %xmm0, %xmm0", "vaddsd\t%xmm2, %xmm0, %xmm0", "decq\t%rcx", "jne\t.L1"]
    cycles, cpu = predict.mca_cycles(body, mca)
    alone, _ = predict.mca_cycles(body[1:], mca)
    # a chain of a mul and an add per iteration: both latencies (3 + 3 on AMD's Zen,
    # 4 + 4 on Intel's cores), longer than the add's alone
    assert cycles >= 6 and cycles > 1.5 * alone and cpu


def test_port_model_counts_by_port_class() -> None:
    body = ["vmulpd\t(%rax), %ymm1, %ymm0", "vaddpd\t%ymm0, %ymm2, %ymm2",
            "vunpcklpd\t%xmm1, %xmm2, %xmm3", "vmovupd\t%ymm2, (%rdx)",
            "vdivsd\t%xmm4, %xmm5, %xmm5", "jne\t.L1"]  # fmt: skip
    p = predict.port_pressure(body, predict.ICE_LAKE)
    assert (p.cycles, p.bound) == (4.0, "divider")
    # 1 mul and 1 add on 2 FP ports, 1 shuffle, 1 store, 5 uops: 1 cycle, FP first
    p = predict.port_pressure(body[:-2], predict.ICE_LAKE)
    assert (p.cycles, p.bound, p.packed) == (1.0, "FP ports", 1.0)
    # a third adder and a second store: the shuffle port binds
    assert predict.port_pressure(body[:-2], predict.GOLDEN_COVE).bound == "shuffle port"


def test_the_host_model_follows_the_cpu_features(tmp_path: Path) -> None:
    info = tmp_path / "cpuinfo"
    info.write_text("model\t\t: 167\nflags\t\t: fpu avx512f avx512_fp16 amx_tile\n")
    assert predict.host_port_model(info) is predict.GOLDEN_COVE
    info.write_text("model\t\t: 167\nflags\t\t: fpu avx512f\n")
    assert predict.host_port_model(info) is predict.ICE_LAKE
    assert predict.host_port_model(tmp_path / "absent") is predict.ICE_LAKE


@pytest.fixture(scope="module")
def compose() -> predict.Predictions:
    if predict.llvm_mca() is None or shutil.which("gcc") is None:
        pytest.skip("llvm-mca or gcc is absent")
    return predict.predict([OPS["ht_compose"], OPS["qv_compose"]], 1000)


def test_a_generated_kernel_is_predicted(compose: predict.Predictions) -> None:
    for name in ("ht_compose", "qv_compose"):
        k = compose.kernels[name]
        assert k.loops and all(per > 0 for _, per in k.loops), name
        assert 0 < k.mca < math.inf and 0 < k.ports < math.inf, name
    assert math.isfinite(compose.ratio("mca", "ht_compose", "qv_compose"))
    assert "llvm-mca -mcpu=native" in compose.note and compose.seconds > 0


def _rows(n: int = 1000) -> list[Row]:
    rows = []
    for _, ht, qv, _ in PAIRS:
        for name, ns in ((ht, 10.0), (qv, 12.0)):
            figures = {"C": Figure([ns, ns]), "numba": Figure([2 * ns, 2 * ns])}
            rows.append(Row(name, n, 100, figures, {}))
    return rows


def test_table_renders_with_and_without_a_prediction(compose: predict.Predictions) -> None:
    without = htqv_markdown(_rows())
    assert "| compose | 0.98 | - | - | 0.83 | 0.83 |" in without
    assert "No prediction was made" in without
    assert "- llvm-mca HT/QV: nothing to compare" in without
    assert "- paper HT/QV ops: off by x" in without
    text = htqv_markdown(_rows(), compose)
    ratio = compose.ratio("mca", "ht_compose", "qv_compose")
    assert f"| compose | 0.98 | {ratio:.2f} |" in text
    assert "- llvm-mca HT/QV: off by x" in text and "of 1 pairs" in text
    assert "`ht_compose` |" in text and "made in" in text
    # timed interleaved, the pair's ratio is the one the predictors are scored on
    pair = Row("ht_compose/qv_compose", 1000, 0, {"HT": Figure([9.0, 9.0]),
               "QV": Figure([10.0, 10.0])}, {})  # fmt: skip
    text = htqv_markdown(_rows(), compose, [pair])
    assert f"| compose | 0.98 | {ratio:.2f} |" in text and " | 0.90 | 0.83 | 0.83 |" in text
    assert "measured C interleaved ratio at N = 1,000:" in text
    measured = [0.9 if ht == "ht_compose" else 10 / 12 for _, ht, _, _ in PAIRS]
    paper = fit([paper_ratio(key) for *_, key in PAIRS], measured).text()
    assert f"- paper HT/QV ops: {paper}" in text and "of 6 pairs" in paper


@needs_cc
def test_without_llvm_mca_the_column_is_a_dash(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(predict, "llvm_mca", lambda: None)
    p = predict.predict([OPS["ht_inverse"], OPS["qv_inverse"]], 64)
    assert math.isnan(p.kernels["ht_inverse"].mca) and p.kernels["ht_inverse"].ports > 0
    assert "llvm-mca not found" in p.note
    assert "| inverse | 0.89 | - |" in htqv_markdown(_rows(64), p)


def test_fit_scores_error_sides_and_orders() -> None:
    f = fit([2.0, 0.5, 1.2, math.nan], [2.0, 1.8, 1.5, 1.0])
    assert (f.pairs, f.sides, f.orders) == (3, 2, 2)
    assert f.error == pytest.approx(math.exp((math.log(3.6) + math.log(1.25)) / 3))


def test_a_failed_prediction_is_a_note(monkeypatch: pytest.MonkeyPatch) -> None:
    """The bench goes on without a prediction: a failure is a note in the report, and
    no pair measured means none is attempted."""

    def fail(*_: object) -> predict.Predictions:
        raise predict.PredictionError("the assembly did not build")

    monkeypatch.setattr(command, "predict", fail)
    subject = catalogue(["ht_apply", "qv_apply"])
    got = command._predictions(subject, command._pairs(subject), 10)
    assert got is not None and got.note == "none made: the assembly did not build"
    assert "| apply | 0.90 | - | - |" in htqv_markdown(_rows(10), got)
    alone = catalogue(["ht_apply"])
    assert command._predictions(alone, command._pairs(alone), 10) is None
