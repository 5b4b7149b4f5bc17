"""The cost model: its counting rules, the paper's tables, and the emitted C.

(a) Each rule of the two conventions on a tiny operation, with the count derived
    by hand in a comment.
(b) Every cell of the paper diff is a match or better, or carries a reason.
(c) The operators in the text of the committed ``generated/c/spatialkernels.c``,
    counted by the paper's rules, equal both the cost the header states and the
    counts of ``compile_operation``: the stated figures are those of the code.
"""

from __future__ import annotations

import dataclasses
import functools
import re
from pathlib import Path

import pytest
import sympy as sp

from spatialgen.catalogue import CATALOGUE
from spatialgen.cost import CLASSES, Counts
from spatialgen.ir import Kernel, Op, is_power_of_two
from spatialgen.paper import NORMALIZED_STAGES, SUMMARY_KERNELS, paper_processors
from spatialgen.parallel import Figure, check_simulation, parallel_figures
from spatialgen.pipeline import compile_catalogue, compile_operation, default_operations, paper_diff
from spatialgen.report import Cell, PaperDiff, render_report, row_text, row_verdict, tally
from spatialgen.schedule import Schedule, optimal_schedule, validate
from spatialgen.spec import Operation, Scalar, Vec, Vec3, operation

C_DIR = Path(__file__).resolve().parents[1] / "generated" / "c"
C_PREFIX = "spatialkernels_"  # every exported C symbol carries the package's prefix


def paper(op: Operation) -> Counts:
    return compile_operation(op).paper


def fma(op: Operation) -> Counts:
    return compile_operation(op, "fma").counts


# ---- (a) the counting rules -------------------------------------------------------------------


@operation()
def negated_product(v: Vec3) -> Scalar:
    return -(v[0] * v[1])


@operation()
def negated_vector(v: Vec3) -> Vec3:
    return -v


@operation()
def doubled_product_sum(v: Vec3) -> Scalar:
    return 2 * v[0] * v[1] + v[2]


@operation()
def halved_product(v: Vec3) -> Scalar:
    return v[0] * v[1] / 2


@operation()
def difference(v: Vec3) -> Scalar:
    return v[0] - v[1] - v[2]


@operation()
def quotient(v: Vec3) -> Scalar:
    return v[0] / v[1]


@operation()
def two_quotients(v: Vec3) -> Vec3:
    return [v[0] / v[2], v[1] / v[2], v[2]]


@operation()
def hypot2(v: Vec3) -> Scalar:
    return sp.sqrt(v[0] ** 2 + v[1] ** 2)


@operation()
def trig_calls(v: Vec3) -> Vec3:
    return [sp.sin(v[0]), sp.cos(v[1]), sp.atan2(v[1], v[2])]


@operation()
def with_constants(v: Vec3) -> Vec3:
    return [v[0] + 1, 3 * v[1], v[2] * sp.Rational(1, 3)]


@operation()
def product_sum(v: Vec3) -> Scalar:
    return v[0] * v[1] + v[2]


@operation()
def dot3(u: Vec3, v: Vec3) -> Scalar:
    return u[0] * v[0] + u[1] * v[1] + u[2] * v[2]


@operation()
def shared_product(v: Vec3) -> Vec(2):
    m = v[0] * v[1]
    return [m + v[2], m - v[2]]


def test_paper_negation_is_free() -> None:
    # v0*v1 is 1 mul; its negation costs nothing
    assert paper(negated_product) == Counts(mul=1)
    # three negations, nothing else
    assert paper(negated_vector) == Counts()


def test_paper_doubling_is_free() -> None:
    # v0*v1 (1 mul), doubled (free), + v2 (1 add)
    assert paper(doubled_product_sum) == Counts(mul=1, add=1)


def test_paper_halving_is_free() -> None:
    # v0*v1 (1 mul), halved (free: a multiplication by 2^-1)
    assert paper(halved_product) == Counts(mul=1)


def test_paper_subtraction_is_an_addition() -> None:
    # (v0 - v1) - v2: two subtractions, two adds
    assert paper(difference) == Counts(add=2)


def test_paper_division_is_a_multiplication() -> None:
    # one division, one mul
    assert paper(quotient) == Counts(mul=1)
    # two divisions by v2 stay two divisions (a shared reciprocal would not pay: 1 div + 2 mul)
    assert paper(two_quotients) == Counts(mul=2)


def test_paper_square_root() -> None:
    # v0^2, v1^2 (2 mul), their sum (1 add), its root (1 sqrt)
    assert paper(hypot2) == Counts(mul=2, add=1, sqrt=1)


def test_paper_trig() -> None:
    # sin, cos and atan2: one trig each
    assert paper(trig_calls) == Counts(trig=3)


def test_paper_constants() -> None:
    # v0 + 1 (1 add), 3 v1 (1 mul: 3 is no power of two), v2/3 as v2 * (1/3) (1 mul)
    assert paper(with_constants) == Counts(mul=2, add=1)


def test_fma_negation_free_scaling_not() -> None:
    # v0*v1 (1 mul), negated: free
    assert fma(negated_product) == Counts(mul=1)
    # v0*v1 (1 mul), halved: a multiplication under this convention (1 mul)
    assert fma(halved_product) == Counts(mul=2)


def test_fma_division_apart() -> None:
    # one division, counted as such
    assert fma(quotient) == Counts(div=1)


def test_fma_fuses_a_multiply_into_its_only_add() -> None:
    # v0*v1 + v2: one fma, neither a mul nor an add left
    assert fma(product_sum) == Counts(fma=1)
    # (u0 v0 + u1 v1) + u2 v2: one of the first two products fuses into the first add,
    # the third into the second add; the other product stays a mul
    assert fma(dot3) == Counts(mul=1, fma=2)
    # v0^2 + v1^2: one square fuses into the add, the other stays (1 mul); 1 sqrt
    assert fma(hypot2) == Counts(mul=1, sqrt=1, fma=1)
    # m = v0*v1 has two uses (m + v2, m - v2): it fuses into neither
    assert fma(shared_product) == Counts(mul=1, add=2)


def test_fma_shares_a_reciprocal() -> None:
    # v0/v2, v1/v2: r = 1/v2 (1 div) then two mul, cheaper than two divisions
    assert fma(two_quotients) == Counts(mul=2, div=1)
    # a single division gains nothing from a reciprocal
    assert fma(quotient) == Counts(div=1)


def test_fma_quat_normalize_is_one_division_and_four_multiplies() -> None:
    op = CATALOGUE["quat_normalize"]
    kernel = compile_operation(op, "fma").kernel
    ops = [ins.op for ins in kernel.body]
    # the normalization proper: r = 1/|q| (1 div), then q_i * r (4 mul)
    assert ops.count(Op.DIV) == 1
    assert ops.count(Op.MUL) == 4 + 4  # the four products and the four squares
    # |q|^2 = (s^2 + x^2) + (y^2 + z^2), reassociated for depth: 4 squares, 3 adds; each
    # inner add fuses one square (2 fma), the outer add has no product to take (1 add),
    # 2 squares stay; with the 4 mul of the scaling: 6 mul, 1 add, 1 div, 1 sqrt, 2 fma
    assert compile_operation(op, "fma").counts == Counts(mul=6, add=1, div=1, sqrt=1, fma=2)
    # the paper's form, Eq. (33): four divisions, 8 mul, 3 add, 1 sqrt
    assert paper(op) == Counts(mul=8, add=3, sqrt=1)


# ---- (b) the paper's tables -------------------------------------------------------------------


@functools.cache
def catalogue_diff() -> PaperDiff:
    return paper_diff(compile_catalogue())


@functools.cache
def catalogue_cells() -> list[Cell]:
    return catalogue_diff().cells()


def test_paper_table_cells_cover_every_table() -> None:
    cells = catalogue_cells()
    # 6 rows x 2 representations x (mul, add, sqrt, procs, cycles)
    assert sum(c.table == "summary" for c in cells) == 60
    # sequential: 15*,12+ / 16*,12+ / 6*,3+ / 30*,16+,2 sqrt / 8*,3+,1 sqrt; parallel: 3 x 2
    assert sum(c.table == "text" for c in cells) == 2 + 2 + 2 + 3 + 3 + 6
    # 8 rows of the Puma table x (mul, add, sqrt, trig)
    assert sum(c.table == "puma_ik" for c in cells) == 32


def test_every_differing_cell_has_a_reason() -> None:
    silent = [c for c in catalogue_cells() if c.verdict != "match" and not c.reason]
    assert not silent, silent


def test_no_paper_cell_is_worse_without_a_reason() -> None:
    unexplained = [
        f"{c.table} {c.operation} {c.representation} normalized={c.normalized} {c.quantity}: "
        f"paper {c.paper}, derived {c.derived} (kernel {c.kernel})"
        for c in catalogue_cells()
        if c.verdict not in ("match", "better") and not c.reason
    ]
    assert not unexplained, "worse than the paper, no reason in reasons.toml:\n" + "\n".join(
        unexplained
    )


def _stages(f: Figure) -> list[str]:
    return list(NORMALIZED_STAGES.get(f.kernel, (f.kernel,)))


def test_every_stated_pair_is_achieved_by_a_schedule() -> None:
    """Each (processors, cycles) a parallel row states: the stages scheduled on that
    many processors, validated and run, take at most that many cycles; one processor
    fewer does not (the pair's processors are the fewest)."""
    kernels = {n: ck.kernel for n, ck in compile_catalogue().items()}
    for f in catalogue_diff().figures:
        for procs, cycles in f.pairs:
            total = fewer = 0
            for name in _stages(f):
                s = optimal_schedule(kernels[name], procs).schedule
                validate(s, kernels[name])
                check_simulation(s, kernels[name], CATALOGUE[name], cases=20)
                total += s.cycles
                if procs > 1:
                    fewer += optimal_schedule(kernels[name], procs - 1).schedule.cycles
            assert total <= cycles, (f.operation, f.representation, procs, cycles)
            assert procs == 1 or fewer > cycles, (f.operation, f.representation, procs, cycles)


def test_parallel_cells_come_from_the_pairs_of_their_row() -> None:
    figures = {(f.table, f.operation, f.representation, f.normalized): f
               for f in catalogue_diff().figures}  # fmt: skip
    parallel = [c for c in catalogue_cells() if c.quantity in ("procs", "cycles")]
    assert len(parallel) == 2 * len(figures)
    for c in parallel:
        f = figures[c.table, c.operation, c.representation, c.normalized]
        pair = (c.pair_procs, c.pair_cycles)
        assert pair in f.pairs
        assert c.derived == pair[0 if c.quantity == "procs" else 1]
        assert c.paper == (f.paper_procs if c.quantity == "procs" else f.paper_cycles)
        assert (c.verdict == "match") == (c.derived == c.paper), c
        assert c.verdict != "better" or (pair[0] <= f.paper_procs and pair[1] <= f.paper_cycles)


def test_the_qv_rows_state_pairs_not_a_mixture() -> None:
    """5 cycles take 9 processors and 6 processors take 6 cycles: not 5 on 6."""
    f = next(f for f in catalogue_diff().figures
             if f.operation == "spatial_transform" and f.representation == "QV"
             and not f.normalized)  # fmt: skip
    assert f.pairs == ((9, 5), (6, 6))
    assert row_text(f) == "6 cycles on 9 -> 5 cycles on 9, or the paper's 6 cycles on 6 (better)"
    report = render_report(catalogue_diff())
    assert (
        "| spatial_transform | - | the paper's 4 cycles on 9 | 6 cycles on 9 -> 5 cycles" in report
    )
    assert "9 -> 6 (better) | 6 -> 5 (better)" not in report


def test_the_tally_counts_a_parallel_row_once() -> None:
    diff = catalogue_diff()
    cells = diff.cells()
    counts = tally(cells)
    parallel = sum(c.quantity in ("procs", "cycles") for c in cells)
    assert sum(counts.values()) == len(cells) - parallel + len(diff.figures)
    rows = {v: sum(row_verdict(f) == v for f in diff.figures) for v in counts}
    single = {v: sum(c.verdict == v for c in cells if c.quantity not in ("procs", "cycles"))
              for v in counts}  # fmt: skip
    assert counts == {v: single[v] + rows[v] for v in counts}
    # QV spatial transform: both cells better, one row better; HT composition: fewer
    # processors at the paper's cycles (better) and the paper's cycles (match): better
    assert rows["better"] == 6 and rows["worse"] == 0
    header = f"{sum(counts.values())} figures compared: {counts['match']} match"
    assert header in render_report(diff)


def test_doubling_figures_count_the_doublings_as_the_paper_does() -> None:
    """QV apply in the paper's 6 cycles needs 7 processors, QV compose in 5 needs 14."""
    by_row = {(f.operation, f.representation, f.normalized): f for f in catalogue_diff().figures}
    apply, compose = by_row["spatial_transform", "QV", False], by_row["composition", "QV", False]
    assert (apply.doublings, apply.doubled_procs, apply.cycles, apply.doubled_cycles_procs) == (
        4, 7, 5, 9)  # fmt: skip
    assert (compose.doubled_procs, compose.cycles, compose.doubled_cycles_procs) == (11, 5, 14)
    for f in by_row.values():
        if not f.doublings:  # nothing changes: the figures of the free doublings
            assert (f.doubled_procs, f.doubled_cycles_procs) == (f.procs, f.cycles_procs)
    assert "| spatial_transform | QV | - | 4 | 9/6 | 7 | 5 | 9 |" in render_report(catalogue_diff())


def test_parallel_figures_reuse_the_schedules_given(monkeypatch: pytest.MonkeyPatch) -> None:
    """A schedule of an equal kernel on P is used; one of another kernel is not."""
    catalogue = compile_catalogue()
    kernels = {n: ck.kernel for n, ck in catalogue.items()}
    procs = paper_processors()
    given: dict[tuple[str, int], Schedule] = {
        (n, procs[n]): optimal_schedule(kernels[n], procs[n]).schedule
        for n in (SUMMARY_KERNELS["spatial_transform", False, "HT"], "ht_normalize")
    }
    other = dataclasses.replace(kernels["quat_mul"], doc="another compilation of quat_mul")
    given["quat_mul", 16] = optimal_schedule(other, 16).schedule
    calls: list[tuple[str, int]] = []

    def counting(kernel: Kernel, processors: int) -> object:
        calls.append((kernel.name, processors))
        return optimal_schedule(kernel, processors)

    monkeypatch.setattr("spatialgen.parallel.optimal_schedule", counting)
    figures = parallel_figures(kernels, CATALOGUE, given)
    assert ("ht_apply", 9) not in calls and ("ht_normalize", 6) not in calls
    assert ("quat_mul", 16) in calls
    assert figures == catalogue_diff().figures


# ---- (c) the operators of the emitted C -------------------------------------------------------

_LIT = r"\(?-?\d[\d.]*(?:e[+-]?\d+)?\)?"
_OPERAND = rf"(?:[A-Za-z_]\w*\[\d+\]|_t\d+|{_LIT})"
_BINARY = re.compile(rf"^({_OPERAND}) (\+|-|\*|/|>=|>|&&) ({_OPERAND})$")
_NEGATION = re.compile(rf"^-({_OPERAND})$")
_FUNCTIONS = "sqrt|sin|cos|atan2|fabs|fmax|fmin|copysign"
_CALL = re.compile(rf"^({_FUNCTIONS})\({_OPERAND}(?:, {_OPERAND})?\)$")
_SELECT = re.compile(rf"^{_OPERAND} \? {_OPERAND} : {_OPERAND}$")
_DEFINE = re.compile(r"^const (?:double|int) _t\d+ = (.+);$")
_STORE = re.compile(rf"^[A-Za-z_]\w*\[\d+\] = {_OPERAND};$")
_UNUSED = re.compile(r"^\(void\)[A-Za-z_]\w*;$")
_FUNCTION = re.compile(r"^void (\w+)\([^)]*\)\n\{\n(.*?)^\}", re.MULTILINE | re.DOTALL)
_DECLARATION = re.compile(r"/\*\n(.*?)\*/\nvoid (\w+)\(", re.DOTALL)
_STATED = re.compile(r"Cost \(paper convention\): (.+)\.")
_CALL_CLASS = {"sqrt": "sqrt", "sin": "trig", "cos": "trig", "atan2": "trig"}


def _is_power_of_two_literal(text: str) -> bool:
    return re.fullmatch(_LIT, text) is not None and is_power_of_two(float(text.strip("()")))


def count_c_statement(rhs: str) -> str | None:
    """The paper's class of one instruction's right-hand side, None if it is free."""
    if m := _BINARY.match(rhs):
        a, op, b = m.groups()
        if op in "+-":
            return "add"
        if op == "*":  # a doubling, halving or negation (a literal 2^k) is free
            free = _is_power_of_two_literal(a) or _is_power_of_two_literal(b)
            return None if free else "mul"
        return "mul" if op == "/" else "cmp"
    if _NEGATION.match(rhs):
        return None
    if m := _CALL.match(rhs):
        return _CALL_CLASS.get(m.group(1), "cmp")
    if _SELECT.match(rhs):
        return "cmp"
    raise AssertionError(f"unparsed instruction: {rhs!r}")


@functools.cache
def c_functions() -> dict[str, list[str]]:
    """The statements of each function of the generated C, by name, in file order."""
    text = (C_DIR / "spatialkernels.c").read_text()
    return {
        name.removeprefix(C_PREFIX): [line.strip() for line in body.splitlines() if line.strip()]
        for name, body in _FUNCTION.findall(text)
    }


def c_text_counts(statements: list[str]) -> dict[str, int]:
    counts = dict.fromkeys(CLASSES, 0)
    for line in statements:
        if _STORE.match(line) or _UNUSED.match(line):
            continue
        m = _DEFINE.match(line)
        assert m, f"a statement that is not one instruction: {line!r}"
        kind = count_c_statement(m.group(1))
        if kind is not None:
            counts[kind] += 1
    return counts


def parse_summary(text: str) -> dict[str, int]:
    """``15 mul, 12 add`` (or ``0 ops``) as counts of every class."""
    counts = dict.fromkeys(CLASSES, 0)
    if text != "0 ops":
        for part in text.split(", "):
            value, cls = part.split(" ")
            assert cls in counts, f"unknown class {cls!r} in {text!r}"
            counts[cls] = int(value)
    return counts


@functools.cache
def stated_costs() -> dict[str, dict[str, int]]:
    """The paper-convention cost each kernel's comment in the header states."""
    text = (C_DIR / "spatialkernels.h").read_text()
    out = {}
    for comment, name in _DECLARATION.findall(text):
        m = _STATED.search(comment)
        assert m, f"{name}: the header states no paper-convention cost"
        out[name.removeprefix(C_PREFIX)] = parse_summary(m.group(1))
    return out


def test_c_parser_classifies_each_form() -> None:
    assert count_c_statement("T[1] * T[5]") == "mul"
    assert count_c_statement("0.5 * _t42") is None
    assert count_c_statement("(-2.0) * _t3") is None
    assert count_c_statement("3.0 * _t3") == "mul"
    assert count_c_statement("_t2 - T[3]") == "add"
    assert count_c_statement("1.0 / _t31") == "mul"
    assert count_c_statement("-_t13") is None
    assert count_c_statement("sqrt(_t30)") == "sqrt"
    assert count_c_statement("atan2(_t1, _t2)") == "trig"
    assert count_c_statement("_t8 >= _t9") == "cmp"
    assert count_c_statement("_t15 && _t16") == "cmp"
    assert count_c_statement("_t10 ? _t11 : _t5") == "cmp"
    with pytest.raises(AssertionError):
        count_c_statement("_t1 * _t2 + _t3")


OPERATIONS = default_operations()


def test_c_defines_every_kernel() -> None:
    assert list(c_functions()) == list(OPERATIONS)
    assert list(stated_costs()) == list(OPERATIONS)


@pytest.mark.parametrize("name", list(OPERATIONS))
def test_c_operators_match_stated_and_compiled_counts(name: str) -> None:
    from_text = c_text_counts(c_functions()[name])
    compiled = compile_operation(OPERATIONS[name]).paper.as_dict()
    assert from_text == stated_costs()[name], f"{name}: C text vs the header's stated cost"
    assert from_text == compiled, f"{name}: C text vs compile_operation"
