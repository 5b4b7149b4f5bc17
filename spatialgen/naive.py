"""The catalogue written a second time, as a user writes it from the definitions:
rotation by two Hamilton products ``q (0, v) q*`` or by the matrix ``R(q)``, inverses
by conjugates and transposes, HT composition as 3x3 matrix products with
``n = o x a``, normalization by dividing by the norm, and no ``algebra.let``.

Each operation has the name of the catalogue operation it computes and is checked
against that operation's independent reference; ``*_by_matrix`` writes the same
rotation through ``R(q)``. :data:`FACTS` are the unit inputs each declares
(``@operation(unit=...)``).
:func:`natural_section` renders the report's section "from natural
specifications" (a part of every catalogue build's ``report.md``): each cell's
count as written, after :func:`spatialgen.rewrite.rewrite`, and the paper's,
SymForce's and wrenfold's figures; each kernel after the stage is checked against
the catalogue's reference (:func:`check_reference`) as well as against the kernel as
written (by the stage itself).

    NAIVE {name: Operation}      FACTS {name: (Unit, ...)}
    natural_rows() -> [NaturalRow]      natural_section(rows) -> markdown
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import sympy as sp

from spatialgen.algebra import Quat, vec3
from spatialgen.catalogue import with_one_normalization
from spatialgen.cost import Counts
from spatialgen.errors import VerificationError
from spatialgen.evaluate import evaluate
from spatialgen.ir import Kernel
from spatialgen.layouts import HT, QV, Mat34, Quat4, Scalar
from spatialgen.layouts import Vec3 as V3
from spatialgen.paper import SUMMARY_KERNELS, TEXT_KERNELS, paper_tables
from spatialgen.references import REFERENCES
from spatialgen.rewrite import SAMPLES, Rewritten, Unit, rewrite, unit
from spatialgen.rewrite import TOLERANCE as AGREEMENT
from spatialgen.samples import sample_inputs
from spatialgen.spec import HTView, Operation, QVView, collect, operation
from spatialgen.verify import TOLERANCE  # the build's: relative to max(1, |reference|)


def _pure(v: sp.Matrix) -> Quat:
    return Quat(sp.Integer(0), v)


def _sandwich(q: Quat, v: sp.Matrix) -> sp.Matrix:
    """``q (0, v) q*``: two Hamilton products; the vector part."""
    return (q * _pure(v) * q.conj()).v


def _matrix(q: Quat) -> sp.Matrix:
    """``R(q)``: its columns are the basis vectors rotated by ``q (0, e) q*``."""
    return sp.Matrix.hstack(*[_sandwich(q, sp.eye(3)[:, i]) for i in range(3)])


def _unit_q(q: Quat) -> Quat:
    norm = sp.sqrt(q.s**2 + q.v.dot(q.v))
    return Quat(q.s / norm, q.v / norm)


def _unit_v(v: sp.Matrix) -> sp.Matrix:
    return v / sp.sqrt(v.dot(v))


def _frame(T: HTView) -> sp.Matrix:
    o, a = T.o, T.a
    return sp.Matrix.hstack(o.cross(a), o, a)


def _five_steps(T: HTView) -> HTView:
    """Sec. 4.2.4 as a user writes it: n = o x a, a'' = a + n x o, o' = a'' x n."""
    n = T.o.cross(T.a)
    a2 = T.a + n.cross(T.o)
    o1 = a2.cross(n)
    return HTView(_unit_v(o1), _unit_v(a2), T.p)


def _qv_unit(A: QVView) -> QVView:
    return QVView(_unit_q(A.q), A.p)


def _declare_normalized(rep: str, normalize: Callable[[Any], Any]) -> None:
    """apply, compose and inverse of ``rep``, each dividing by the norm once per call."""
    for verb in ("apply", "compose", "inverse"):
        op = with_one_normalization(globals()[f"{rep}_{verb}"], normalize)
        globals()[op.name] = op


@operation(section="4.2.1")
def ht_apply(T: HT, v: V3) -> V3:
    """``R v + p`` with R = [o x a, o, a], as a 3x3 product."""
    return _frame(T) * v + T.p


@operation(section="4.2.2")
def ht_compose(T: HT, U: HT) -> HT:
    """``T U`` as 3x3 products of the recovered frames, and ``R_T p_U + p_T``."""
    R = _frame(T) * _frame(U)
    return HTView(R[:, 1], R[:, 2], _frame(T) * U.p + T.p)


@operation(section="4.2.3")
def ht_inverse(T: HT) -> HT:
    """``[R^T | -R^T p]`` by the transpose of the recovered frame."""
    Rt = _frame(T).T
    return HTView(Rt[:, 1], Rt[:, 2], -Rt * T.p)


@operation(section="4.2.4", unit=())
def ht_normalize(T: HT) -> HT:
    """The five steps as a user writes them, each normalization a division by the norm."""
    return _five_steps(T)


@operation(section="3.2", unit=("q",))
def quat_rotate(q: Quat4, v: V3) -> V3:
    """``q (0, v) q*``: two Hamilton products."""
    return _sandwich(q, v)


@operation(section="3.2", unit=("q",))
def quat_rotate_by_matrix(q: Quat4, v: V3) -> V3:
    """``R(q) v``, R(q) built by rotating the basis vectors."""
    return _matrix(q) * v


@operation(section="2")
def quat_mul(q: Quat4, r: Quat4) -> Quat4:
    """The Hamilton product as the algebra defines it."""
    return q * r


@operation(section="4.2.4")
def quat_normalize(q: Quat4) -> Quat4:
    """``q / sqrt(q.q)``."""
    return _unit_q(q)


@operation(section="4.2.1")
def qv_apply(T: QV, v: V3) -> V3:
    """``q (0, v) q* + p``."""
    return _sandwich(T.q, v) + T.p


@operation(section="4.2.1")
def qv_apply_by_matrix(T: QV, v: V3) -> V3:
    """``R(q) v + p``."""
    return _matrix(T.q) * v + T.p


@operation(section="4.2.2")
def qv_compose(A: QV, B: QV) -> QV:
    """``(q q', q (0, p') q* + p)``."""
    return QVView(A.q * B.q, _sandwich(A.q, B.p) + A.p)


@operation(section="4.2.3")
def qv_inverse(A: QV) -> QV:
    """``(q*, -q* (0, p) q)`` by the conjugate."""
    qi = A.q.conj()
    return QVView(qi, -_sandwich(qi, A.p))


_declare_normalized("ht", _five_steps)
_declare_normalized("qv", _qv_unit)


@operation(section="3.1", unit=("k",))
def ht_from_axis_angle(k: V3, theta: Scalar) -> HT:
    """Rodrigues: ``R = I + sin(t) K + (1 - cos(t)) K^2``, K the cross-product matrix."""
    kx, ky, kz = k
    K = sp.Matrix([[0, -kz, ky], [kz, 0, -kx], [-ky, kx, 0]])
    R = sp.eye(3) + sp.sin(theta) * K + (1 - sp.cos(theta)) * K * K
    return HTView(R[:, 1], R[:, 2], vec3([0, 0, 0]))


@operation(section="3.2", unit=("k",))
def quat_from_axis_angle(k: V3, theta: Scalar) -> Quat4:
    """``[cos(t/2), k sin(t/2)]``."""
    return Quat(sp.cos(theta / 2), k * sp.sin(theta / 2))


@operation(section="3.2 and 4.1")
def ht_from_qv(T: QV) -> HT:
    R = _matrix(T.q)
    return HTView(R[:, 1], R[:, 2], T.p)


@operation(section="4.1")
def ht_to_mat34(T: HT) -> Mat34:
    """``[o x a, o, a | p]`` row by row."""
    return [e for i in range(3) for e in [*_frame(T).row(i), T.p[i]]]


@operation(section="3.2 and 4.1")
def qv_to_mat34(T: QV) -> Mat34:
    R = _matrix(T.q)
    return [e for i in range(3) for e in [*R.row(i), T.p[i]]]


NAIVE: dict[str, Operation] = {op.name: op for op in collect(dict(globals()))}
"""Every naive operation, by the name of the catalogue operation it computes
(``*_by_matrix``: the same as the name without the suffix)."""

FACTS: dict[str, tuple[Unit, ...]] = {name: unit(op, *op.unit) for name, op in NAIVE.items()}
"""The declared facts: which inputs are unit (the catalogue's documented domain)."""


def catalogue_name(name: str) -> str:
    """The catalogue operation (and reference) a naive operation computes."""
    return name.removesuffix("_by_matrix")


# SymForce 0.12 and wrenfold 0.5 on the same natural forms (mul, add), measured
# on the project's inputs (issue 11).
OTHERS: dict[str, dict[str, tuple[int, int]]] = {
    "quat_rotate": {"SymForce 0.12": (18, 17), "wrenfold 0.5": (24, 17)},
    "qv_compose": {"SymForce 0.12": (34, 32), "wrenfold 0.5": (40, 32)},
}


@dataclass(frozen=True)
class NaturalRow:
    name: str
    before: Counts
    after: Counts
    paper: tuple[int, int] | None
    form: str


def paper_figures() -> dict[str, tuple[int, int]]:
    """The paper's (mul, add) by kernel: the summary table and the running text."""
    tables = paper_tables()
    found: dict[str, tuple[int, int]] = {}
    for row in tables["summary"]:
        for rep in ("HT", "QV"):
            cell = row[rep.lower()]
            found[SUMMARY_KERNELS[row["operation"], row["normalized"], rep]] = (
                cell["mul"], cell["add"])  # fmt: skip
    for row in tables["text"]:
        kernel = TEXT_KERNELS.get(row["what"])
        if kernel and "mul" in row:
            found.setdefault(kernel[1], (row["mul"], row["add"]))
    return found


CASES = 200
"""Random valid inputs on which each rewritten kernel is checked against the reference."""


def natural_rows(
    run: Callable[[Operation, tuple[Unit, ...]], Rewritten] = rewrite,
) -> list[NaturalRow]:
    """Each naive operation: its count as written and after the rewrite stage, whose
    kernel is checked against the catalogue's independent reference.

    Raises:
        VerificationError: a kernel disagrees with the reference.
    """
    paper = paper_figures()
    rows = []
    for name, op in NAIVE.items():
        done = run(op, FACTS.get(name, ()))
        check_reference(name, done.kernel)
        rows.append(NaturalRow(name, done.before, done.after, paper.get(catalogue_name(name)),
                               done.form))  # fmt: skip
    return rows


def check_reference(name: str, kernel: Kernel) -> None:
    """``kernel`` (of naive operation ``name``) against the reference of the catalogue
    operation it computes, on :data:`CASES` inputs of the catalogue's domain (the
    rewrite stage has already checked it against the kernel as written).

    Raises:
        VerificationError: it disagrees.
    """
    op = NAIVE[name]
    inputs = sample_inputs(op, CASES, seed=3)
    got = evaluate(kernel, inputs)
    result = REFERENCES[catalogue_name(name)](*[inputs[p.name] for p in op.inputs])
    wants = result if isinstance(result, tuple) else (result,)
    for port, w in zip(op.outputs, wants, strict=True):
        err = float(np.max(np.abs(got[port.name] - w) / np.maximum(1.0, np.abs(w))))
        if not err <= TOLERANCE:
            raise VerificationError(
                f"naive {name}: the rewritten kernel is {err:.3g} (relative) from the "
                f"reference of {catalogue_name(name)} (tolerance {TOLERANCE:g})"
            )


def _pair(c: Counts) -> str:
    extra = [f"{v} {k}" for k, v in c.as_dict().items() if v and k not in ("mul", "add")]
    return f"{c.mul}/{c.add}" + (f" + {', '.join(extra)}" if extra else "")


def natural_section(rows: list[NaturalRow]) -> str:
    """The report section "from natural specifications" (markdown)."""
    lines = [
        "## From natural specifications",
        "",
        "Each operation written as a user writes it from the definitions "
        "(`spatialgen.naive`: rotation as `q (0, v) q*` or `R(q) v`, inverses by "
        "conjugates, normalization as a division by the norm), counted as written and "
        "after the rewrite stage (`spatialgen.rewrite`: normalized vectors bound as "
        "values, reduction modulo the declared unit constraints, kernel extraction); "
        "mul/add under the paper's convention. Each kernel after the stage agrees with "
        f"the kernel as written on {SAMPLES} random valid inputs (within {AGREEMENT:g}) "
        f"and with the catalogue's independent reference on {CASES} more (within "
        f"{TOLERANCE:g} relative).",
        "",
        "| operation | as written | after | paper | SymForce 0.12 | wrenfold 0.5 | verdict |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        base = catalogue_name(r.name)
        others = OTHERS.get(r.name, {})
        fig = [f"{m}/{a}" if (m, a) != (0, 0) else "" for m, a in [others.get(k, (0, 0)) for k in
               ("SymForce 0.12", "wrenfold 0.5")]]  # fmt: skip
        if r.paper is None:
            paper, verdict = "", "no paper figure"
        else:
            paper = f"{r.paper[0]}/{r.paper[1]}"
            ops, ref = r.after.mul + r.after.add, sum(r.paper)
            at_most = r.after.mul <= r.paper[0] and r.after.add <= r.paper[1]
            verdict = ("below the paper" if at_most and ops < ref else "the paper's"
                       if at_most else "above the paper")  # fmt: skip
        name = r.name if base == r.name else f"{r.name} ({base})"
        lines.append(f"| `{name}` | {_pair(r.before)} | {_pair(r.after)} | {paper} | "
                     f"{fig[0]} | {fig[1]} | {verdict} |")  # fmt: skip
    return "\n".join(lines) + "\n"
