"""The rewrite stage on naturally written operations (issue 11).

(a) Every naive operation computes what its catalogue operation's independent
    reference computes, as written and after the stage.
(b) After the stage, every naive QV cell and quaternion cell is at or below the
    paper's count; the stage never makes a count worse.
(c) A naturally written chain of 32 QV compositions traces and compiles in linear
    size (products are materialized while traced).
(d) The report section renders a row per naive operation.
"""

from __future__ import annotations

import functools
import time

import numpy as np
import pytest

from spatialgen.cost import PAPER
from spatialgen.evaluate import evaluate
from spatialgen.layouts import Port
from spatialgen.naive import (
    FACTS,
    NAIVE,
    NaturalRow,
    catalogue_name,
    natural_section,
    paper_figures,
)
from spatialgen.references import REFERENCES
from spatialgen.rewrite import Rewritten, compile_paper, rewrite, unit
from spatialgen.samples import sample_inputs
from spatialgen.spec import QV, Operation

QV_CELLS = [n for n in NAIVE if catalogue_name(n) in paper_figures() and not n.startswith("ht_")]


@functools.cache
def rewritten(name: str) -> Rewritten:
    return rewrite(NAIVE[name], FACTS.get(name, ()))


def _matches_reference(op: Operation, name: str) -> None:
    inputs = sample_inputs(op, 200, seed=3)
    got = evaluate(compile_paper(op), inputs)["out"]
    want = REFERENCES[catalogue_name(name)](*[inputs[p.name] for p in op.inputs])
    assert np.allclose(got, want, atol=1e-9), name


@pytest.mark.parametrize("name", list(NAIVE))
def test_naive_matches_reference(name: str) -> None:
    _matches_reference(NAIVE[name], name)
    _matches_reference(rewritten(name).op, name)


@pytest.mark.parametrize("name", QV_CELLS)
def test_qv_cells_reach_the_paper(name: str) -> None:
    r = rewritten(name)
    paper = paper_figures()[catalogue_name(name)]
    assert r.after.mul <= paper[0] and r.after.add <= paper[1], (name, r.after, paper)


@pytest.mark.parametrize("name", list(NAIVE))
def test_never_worse(name: str) -> None:
    r = rewritten(name)
    assert r.after.total <= r.before.total


def test_rotation_forms() -> None:
    # the headline cells of issue 11: 24/17 -> 15/12 and 40/32 -> 31/27
    rot, comp = rewritten("quat_rotate"), rewritten("qv_compose")
    assert (rot.before.mul, rot.before.add, rot.after.mul, rot.after.add) == (24, 17, 15, 12)
    assert (comp.before.mul, comp.before.add, comp.after.mul, comp.after.add) == (40, 32, 31, 27)


def test_undeclared_unit_is_not_assumed() -> None:
    # without the fact, the sandwich is not reduced (q need not be unit)
    r = rewrite(NAIVE["quat_rotate"])
    assert r.after.mul + r.after.add > 27


def _chain(k: int) -> Operation:
    return Operation(
        f"qv_chain{k}",
        tuple(Port(f"A{i}", QV) for i in range(k + 1)),
        (Port("out", QV),),
        lambda *xs: functools.reduce(NAIVE["qv_compose"].body, xs),
    )


def test_chain_of_32_builds_in_linear_size() -> None:
    start = time.perf_counter()
    counts = PAPER.count(compile_paper(_chain(32)))
    assert time.perf_counter() - start < 15.0  # was > 300 s in tracing alone
    assert (counts.mul, counts.add) == (32 * 40, 32 * 32)


def test_chain_rewrite_improves() -> None:
    op = _chain(2)
    r = rewrite(op, unit(op, "A0", "A1", "A2"))
    assert r.after.total < r.before.total


def test_section_renders() -> None:
    rows = [NaturalRow(n, rewritten(n).before, rewritten(n).after,
                       paper_figures().get(catalogue_name(n)), rewritten(n).form)
            for n in ("quat_rotate", "qv_compose")]  # fmt: skip
    text = natural_section(rows)
    assert "| `quat_rotate` | 24/17 | 15/12 | 15/12 | 18/17 | 24/17 | the paper's |" in text
