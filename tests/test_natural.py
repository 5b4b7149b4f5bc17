"""The rewrite stage on naturally written operations (issue 11).

(a) Every naive operation computes what its catalogue operation's independent
    reference computes, as written and after the stage.
(b) After the stage, every naive cell with a paper figure is at or below the
    paper's count (the normalized HT cells included: 48 -> 45 mul); the stage never
    makes a count worse.
(c) A naturally written chain of k QV compositions traces and compiles in linear
    size (products are materialized while traced), and the stage brings it to k
    times the single composition's 31/27, a chain of 32 within the issue's 15 s.
(d) The report section renders a row per naive operation, and a catalogue build
    writes it into report.md.
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import pytest
import sympy as sp

from spatialgen import pipeline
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
from spatialgen.rewrite import Rewritten, compile_paper, materialize_normalized, rewrite, unit
from spatialgen.samples import sample_inputs
from spatialgen.spec import QV, Operation

PAPER_CELLS = [n for n in NAIVE if catalogue_name(n) in paper_figures()]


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


@pytest.mark.parametrize("name", PAPER_CELLS)
def test_cells_reach_the_paper(name: str) -> None:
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


def test_normalized_ht_reaches_the_paper() -> None:
    # sympy folds o''/|o''| into every product of the frame as written (48 mul); bound
    # as values and kept as written (the five steps' own nesting), each is one
    # division, as in the paper's count (45)
    for name in ("ht_apply_normalized", "ht_inverse_normalized"):
        r = rewritten(name)
        assert (r.before.mul, r.after.mul, r.after.sqrt) == (48, 45, 2), name
        assert r.form.endswith("normalized vectors as written"), r.form
    traced, bound = materialize_normalized(NAIVE["ht_apply_normalized"].trace())
    assert len(bound) == 6 and len(traced.bindings) == 6  # o'' and a'', three each
    # a vector of symbols is a unit group as it is: nothing to bind
    assert materialize_normalized(NAIVE["quat_normalize"].trace())[1] == frozenset()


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


def _rewrite_chain(k: int) -> Rewritten:
    op = _chain(k)
    return rewrite(op, unit(op, *[f"A{i}" for i in range(k + 1)]))


def test_chain_reaches_the_composition_count() -> None:
    # each product of unit quaternions stays a unit leaf for the next rotation, so
    # every composition is reduced as the single one is (was 71/59 for k = 2)
    for k in (2, 4):
        r = _rewrite_chain(k)
        assert (r.after.mul, r.after.add) == (k * 31, k * 27), (k, r.after)


def _size(op: Operation) -> int:
    traced = op.trace()
    return sum(int(sp.count_ops(e)) for e in
               [v for _, v in traced.bindings] + [e for _, _, e in traced.outputs])  # fmt: skip


def test_chain_of_32_builds_in_linear_size() -> None:
    """Tracing is linear (a Hamilton product is a value, not a tree: 80 operations per
    composition at every length), and the stage reaches k times one composition's
    count. The time per k is measured by ``scripts/bench_chains.py``, not here."""
    assert _size(_chain(32)) == 8 * _size(_chain(4)) == 32 * 80
    counts = PAPER.count(compile_paper(_chain(32)))
    r = _rewrite_chain(32)
    assert (counts.mul, counts.add) == (32 * 40, 32 * 32)
    assert (r.after.mul, r.after.add) == (32 * 31, 32 * 27)


def test_section_renders() -> None:
    rows = [NaturalRow(n, rewritten(n).before, rewritten(n).after,
                       paper_figures().get(catalogue_name(n)), rewritten(n).form)
            for n in ("quat_rotate", "qv_compose")]  # fmt: skip
    text = natural_section(rows)
    assert "| `quat_rotate` | 24/17 | 15/12 | 15/12 | 18/17 | 24/17 | the paper's |" in text


def test_a_build_writes_the_section(tmp_path: Path) -> None:
    config = pipeline.BuildConfig(out=tmp_path, targets=("python",), cases=20)
    report = pipeline.build(config).files["report.md"]
    section = report[report.index("## From natural specifications") :]
    assert section.index("## Renormalization") > 0  # before the drift study, which ends it
    for row in ("| `qv_compose` | 40/32 | 31/27 | 31/27 | 34/32 | 40/32 | the paper's |",
                "| `ht_apply_normalized` | 48/28 + 2 sqrt | 45/28 + 2 sqrt | 45/28 |"):  # fmt: skip
        assert row in section, row
    assert "above the paper" not in section


def test_the_stage_finds_nothing_cheaper_in_the_paper_forms() -> None:
    """Item 4 of the issue: the stage run on the paper-form catalogue itself, with
    the unit inputs each operation declares. It finds no cheaper form for any
    operation (34, about 4 s), which is why builds skip the stage for them
    (``search=False``); a form it finds would be a finding to report, so this fails then."""
    from spatialgen.catalogue import CATALOGUE
    from spatialgen.corrections import CORRECTIONS

    for name, op in {**CATALOGUE, **CORRECTIONS}.items():
        assert not op.search, name
        done = rewrite(op, unit(op, *op.unit))
        assert (done.after.mul, done.after.add) == (done.before.mul, done.before.add), name
