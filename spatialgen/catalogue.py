"""The operation catalogue: Sections 3 and 4 of Funda & Paul (1988), in the
paper's forms, plus the constructors and conversions around them.

Layouts (every target): HT ``[ox, oy, oz, ax, ay, az, px, py, pz]`` with
``n = o x a`` recovered; QV ``[s, x, y, z, px, py, pz]``; Quat ``[s, x, y, z]``;
Mat34 ``[R | p]`` row-major.

``_normalized`` operations renormalize the rotational operator at every call,
one normalization per call as the paper counts it: ``apply`` and ``inverse``
normalize their input operator, ``compose`` normalizes its result (so that a
chain of compositions does not drift). A zero operator has no direction: its
normalization divides 0 by 0 and every output that depends on the normalized
rotation is NaN, in every target (a translation that does not, such as the p
that ``ht_normalize`` passes through, stays as it is).
"""

from __future__ import annotations

import dataclasses
import inspect
from collections.abc import Callable
from typing import Any

import sympy as sp

from spatialgen.algebra import Quat, cross, dot, let, normalized, normalized_scaled, vec3
from spatialgen.spec import (
    EPSILON,
    HT,
    QV,
    HTView,
    Mat34,
    Mat34View,
    Operation,
    Quat4,
    QVView,
    Scalar,
    collect,
    operation,
)
from spatialgen.spec import Vec3 as V3


def _ht_normalize(T: HTView) -> HTView:
    """The five-step procedure of Sec. 4.2.4 (30 mul, 16 add, 2 sqrt)."""
    n = cross(T.o, T.a)  # 1. n = o x a, the o-a plane taken as right
    a1 = cross(n, T.o)  # 2. a' = n x o
    a2 = T.a + a1  # 3. a'' = a + a'
    o1 = cross(a2, n)  # 4. o' = a'' x n
    return HTView(vec3(normalized(list(o1))), vec3(normalized(list(a2))), T.p)  # 5.


def _ht_normalize_scaled(T: HTView) -> HTView:
    """The five steps on (o, a) divided by their largest |component| m, each result
    normalized by :func:`~spatialgen.algebra.normalized_scaled`; a' is NaN with o'."""
    # unevaluated: sympy would compare every pair of arguments to simplify (seconds)
    (m,) = let([sp.Max(*[sp.Abs(e) for e in [*T.o, *T.a]], evaluate=False)])
    o = vec3(let([e / m for e in T.o]))
    a = vec3(let([e / m for e in T.a]))
    n = cross(o, a)
    a2 = a + cross(n, o)
    # o x a below rounding noise (o, a parallel to the precision): no direction
    o_unit = normalized_scaled(list(cross(a2, n)), floor=1024 * EPSILON)
    return HTView(vec3(o_unit), vec3(normalized_scaled(list(a2), nan_with=o_unit[0])), T.p)


_DOCS = {
    "ht_apply": "``ht_apply`` after renormalizing the operator T (five-step procedure).",
    "ht_compose": "``ht_compose`` whose result is renormalized (five-step procedure), so a "
    "chain\nof compositions does not drift.",
    "ht_inverse": "``ht_inverse`` of the renormalized operator T (five-step procedure).",
    "qv_apply": "``qv_apply`` after normalizing the operator's quaternion, Eq. (33).",
    "qv_compose": "``qv_compose`` whose result quaternion is normalized, Eq. (33), so a "
    "chain\nof compositions does not drift.",
    "qv_inverse": "``qv_inverse`` of the operator with its quaternion normalized, Eq. (33).",
}
_SECTIONS = {"apply": "4.2.1 and 4.2.4", "compose": "4.2.2 and 4.2.4", "inverse": "4.2.3 and 4.2.4"}
# the arguments of each operation, as its plain form names them
_PARAMS = {("ht", "compose"): ("T", "U"), ("qv", "compose"): ("A", "B"),
           ("ht", "inverse"): ("T",), ("qv", "inverse"): ("A",)}  # fmt: skip


def with_one_normalization(
    plain: Operation, normalize: Callable[[Any], Any], suffix: str = "", doc: str = ""
) -> Operation:
    """``<rep>_<verb>_normalized<suffix>`` of ``plain`` (``<rep>_<verb>``, verb apply,
    compose or inverse), with one renormalization per call by ``normalize``: apply
    and inverse normalize their operator, compose its result (so that a chain of
    compositions does not drift). Apply and inverse assume nothing of their operator;
    compose assumes its operands rigid, as the plain form does."""
    rep, verb = plain.name.split("_", 1)
    layout = plain.inputs[0].layout
    bodies: dict[str, Callable[..., Any]] = {
        "apply": lambda X, v: plain.body(normalize(X), v),
        "compose": lambda X, Y: normalize(plain.body(X, Y)),
        "inverse": lambda X: plain.body(normalize(X)),
    }
    body = bodies[verb]
    names = _PARAMS.get((rep, verb), ("T", "v"))
    annotations = [layout, V3][: len(names)] if verb == "apply" else [layout] * len(names)
    body.__signature__ = inspect.Signature(  # type: ignore[attr-defined]
        [inspect.Parameter(n, inspect.Parameter.POSITIONAL_OR_KEYWORD) for n in names]
    )
    body.__annotations__ = {**dict(zip(names, annotations, strict=True)),
                            "return": plain.outputs[0].layout}  # fmt: skip
    body.__name__ = f"{rep}_{verb}_normalized{suffix}"
    body.__doc__ = doc
    note = " (scaled)" if suffix else ""
    # apply and inverse take an operator that has drifted; compose, rigid operands
    unit = None if verb == "compose" else ()
    return operation(section=_SECTIONS[verb] + note, unit=unit)(body)


def _qv_normalizer(normalize: Callable[[Quat], Quat]) -> Callable[[QVView], QVView]:
    return lambda A: QVView(normalize(A.q), A.p)


_NORMALIZERS: dict[tuple[str, str], Callable[[Any], Any]] = {
    ("ht", ""): _ht_normalize,
    ("ht", "_scaled"): _ht_normalize_scaled,
    ("qv", ""): _qv_normalizer(Quat.normalized),
    ("qv", "_scaled"): _qv_normalizer(Quat.normalized_scaled),
}


def _declare_normalized(rep: str, suffix: str = "") -> None:
    """Declare apply, compose and inverse with one normalization each, in this order."""
    for verb in ("apply", "compose", "inverse"):
        plain = globals()[f"{rep}_{verb}"]
        op = with_one_normalization(plain, _NORMALIZERS[rep, suffix], suffix, _DOCS[plain.name])
        globals()[op.name] = op


@operation(section="4.2.1, Eq. (22)")
def ht_apply(T: HT, v: V3) -> V3:
    """Transform a point by a homogeneous transform: ``R v + p``, n recovered as o x a."""
    x, y, z = v
    return T.n * x + T.o * y + T.a * z + T.p


@operation(section="4.2.2, Eq. (24)")
def ht_compose(T: HT, U: HT) -> HT:
    """Compose two homogeneous transforms: ``T U`` (U applied first)."""
    # Eq. (24): rows x, y, z of [n o a] dotted with o', a', p'; n' is never needed.
    R = T.R
    return HTView(R * U.o, R * U.a, R * U.p + T.p)


@operation(section="4.2.3, Eq. (28)")
def ht_inverse(T: HT) -> HT:
    """Invert a homogeneous transform: ``[R^T | -R^T p]``."""
    # Eq. (28): the rotation transposes; p becomes -(p.n, p.o, p.a).
    n = T.n
    o_new = vec3([n[1], T.o[1], T.a[1]])
    a_new = vec3([n[2], T.o[2], T.a[2]])
    return HTView(o_new, a_new, -vec3([dot(T.p, n), dot(T.p, T.o), dot(T.p, T.a)]))


@operation(section="4.2.4, five-step procedure", unit=())
def ht_normalize(T: HT) -> HT:
    """Renormalize the rotation of a homogeneous transform by the paper's five steps:
    n = o x a, a' = n x o, a'' = a + a', o' = a'' x n, then o'/|o'| and a''/|a''|.
    The translation is passed through."""
    return _ht_normalize(T)


_declare_normalized("ht")


@operation(section="3.2, Eq. (20)", unit=("q",))
def quat_rotate(q: Quat4, v: V3) -> V3:
    """Rotate a vector by a unit quaternion: ``v + 2s(u x v) + 2u x (u x v)``."""
    return q.rotate(v)


@operation(section="2, Eq. (6)")
def quat_mul(q: Quat4, r: Quat4) -> Quat4:
    """Hamilton product ``q * r``: ``[s s' - u.u', s u' + s' u + u x u']``."""
    return q * r


@operation(section="4.2.4, Eq. (33)")
def quat_normalize(q: Quat4) -> Quat4:
    """``q / |q|``: four divisions by one square root."""
    return q.normalized()


@operation(section="4.2.1, Eq. (23)")
def qv_apply(T: QV, v: V3) -> V3:
    """Transform a point by a quaternion/vector pair: ``q v q^-1 + p``."""
    return T.q.rotate(v) + T.p


@operation(section="4.2.2, Eq. (26)")
def qv_compose(A: QV, B: QV) -> QV:
    """Compose two quaternion/vector pairs: ``(q q', q p' q^-1 + p)`` (B applied first)."""
    return QVView(A.q * B.q, A.q.rotate(B.p) + A.p)


@operation(section="4.2.3, Eq. (31)")
def qv_inverse(A: QV) -> QV:
    """Invert a quaternion/vector pair: ``(q^-1, -q^-1 p q)``, q a unit quaternion."""
    qi = A.q.conj()
    return QVView(qi, -qi.rotate(A.p))


_declare_normalized("qv")


# ---- the scaled variants: right over the whole range, NaN where undefined ---------------------
#
# The paper-counted kernels square the operator's components, so they are right
# only where the squares neither overflow nor underflow (see the module doc and
# README); the variants divide by the largest |component| first. They cost
# more and are counted (their docs state both costs); the paper's are unchanged.

_HT_SCALING = """The operator (o, a) is first divided by its largest |component| m, so that
the five steps see it at unit scale, and o'', a'' are each divided by their largest
|component| before they are squared: right over the whole range of the precision.
The five steps are not homogeneous (a'' = a + (o x a) x o): where o, a are not
orthogonal, the error is split as the paper's kernel splits that of (o, a)/m;
a scaled rotation gives the rotation. A zero, infinite or NaN (o, a), or o
parallel to a (|o'' x n| at most 1024 eps, eps of the working precision, for the
operator over m: rounding noise), has no direction: every output that depends on
the rotation is NaN (a' is made NaN with o', by a comparison and a selection).
Paper count, beside the paper kernel's: 12 mul more (the divisions by the
largest |components|), 2 add more, 25 cmp (abs, max, and the two guards)."""

_Q_SCALING = """q is divided by its largest |component| m before it is squared, then by
the norm of q/m: right over the whole range of the precision. A zero, infinite or
NaN q gives NaN in every output that depends on it. Paper count, beside the paper
kernel's: 4 mul more (the divisions by m) and 7 cmp (abs, max)."""


@operation(section="4.2.4, five-step procedure (scaled)", unit=())
def ht_normalize_scaled(T: HT) -> HT:
    return _ht_normalize_scaled(T)


_declare_normalized("ht", "_scaled")


@operation(section="4.2.4, Eq. (33) (scaled)")
def quat_normalize_scaled(q: Quat4) -> Quat4:
    return q.normalized_scaled()


_declare_normalized("qv", "_scaled")


def _document_scaled() -> None:
    """Each variant's doc: what it computes (its paper kernel's first line), then how."""
    for name in [
        n for n, v in globals().items() if isinstance(v, Operation) and n.endswith("_scaled")
    ]:
        op = globals()[name]
        base = globals()[op.name.removesuffix("_scaled")]
        how = _HT_SCALING if op.name.startswith("ht") else _Q_SCALING
        doc = f"{base.doc}\n\nScaled variant of ``{base.name}``.\n{how}"
        globals()[op.name] = dataclasses.replace(op, doc=doc)


_document_scaled()


@operation(section="3.1, Eq. (15)", unit=("k",))
def ht_from_axis_angle(k: V3, theta: Scalar) -> HT:
    """The transform ``Rot(k, theta)`` of Eq. (15), no translation; k a unit axis.
    Stores columns o and a of the matrix."""
    S, C = sp.sin(theta), sp.cos(theta)
    V = 1 - C
    kx, ky, kz = k
    o = vec3([ky * kx * V - kz * S, ky * ky * V + C, ky * kz * V + kx * S])
    a = vec3([kz * kx * V + ky * S, kz * ky * V - kx * S, kz * kz * V + C])
    return HTView(o, a, vec3([0, 0, 0]))


@operation(section="3.2", unit=("k",))
def quat_from_axis_angle(k: V3, theta: Scalar) -> Quat4:
    """The unit quaternion ``[cos(theta/2), k sin(theta/2)]``; k a unit axis."""
    half = theta / 2
    return Quat(sp.cos(half), k * sp.sin(half))


def _rotation_from_quat(q: Quat) -> sp.Matrix:
    s, (x, y, z) = q.s, q.v
    return sp.Matrix(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - s * z), 2 * (x * z + s * y)],
            [2 * (x * y + s * z), 1 - 2 * (x * x + z * z), 2 * (y * z - s * x)],
            [2 * (x * z - s * y), 2 * (y * z + s * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def _quat_from_rotation(R: sp.Matrix) -> Quat:
    """Shepperd's method, branch-free: take the square root of the largest of
    4s^2, 4x^2, 4y^2, 4z^2 (never small: it is at least 1), and the other three
    components from off-diagonal sums divided by it. Correct for every rotation,
    180 degrees included. The result has a non-negative largest component."""
    t = [
        1 + R[0, 0] + R[1, 1] + R[2, 2],
        1 + R[0, 0] - R[1, 1] - R[2, 2],
        1 - R[0, 0] + R[1, 1] - R[2, 2],
        1 - R[0, 0] - R[1, 1] + R[2, 2],
    ]
    d_s = [R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]  # 4s*(x, y, z)
    d_xy, d_xz, d_yz = R[0, 1] + R[1, 0], R[0, 2] + R[2, 0], R[1, 2] + R[2, 1]
    # Case k: component k is sqrt(t_k)/2, the others are (pair sum)/(2 sqrt(t_k)).
    cases = [
        (t[0], (None, d_s[0], d_s[1], d_s[2])),
        (t[1], (d_s[0], None, d_xy, d_xz)),
        (t[2], (d_s[1], d_xy, None, d_yz)),
        (t[3], (d_s[2], d_xz, d_yz, None)),
    ]
    c0 = sp.And(t[0] >= t[1], t[0] >= t[2], t[0] >= t[3])
    c1 = sp.And(t[1] >= t[2], t[1] >= t[3])
    c2 = t[2] >= t[3]
    conds = [c0, c1, c2, sp.true]
    (tmax,) = let([sp.Piecewise(*[(case[0], c) for case, c in zip(cases, conds, strict=True)])])
    (r,) = let([sp.sqrt(tmax)])
    (h,) = let([1 / (2 * r)])
    comps = []
    for i in range(4):
        pieces = []
        for (_, others), c in zip(cases, conds, strict=True):
            pieces.append((r / 2 if others[i] is None else others[i] * h, c))
        comps.append(sp.Piecewise(*pieces))
    return Quat.from_elems(comps)


@operation(section="3.2 and 4.1")
def ht_from_qv(T: QV) -> HT:
    """The homogeneous transform of a quaternion/vector pair (q a unit quaternion):
    columns o and a of the rotation matrix of q, and p."""
    R = _rotation_from_quat(T.q)
    return HTView(R[:, 1], R[:, 2], T.p)


@operation(section="3.2 and 4.1")
def qv_from_ht(T: HT) -> QV:
    """The quaternion/vector pair of a homogeneous transform, by Shepperd's method
    (n recovered as o x a); robust for every rotation, 180 degrees included. Of q
    and -q it returns the one whose largest component is positive."""
    return QVView(_quat_from_rotation(T.R), T.p)


@operation(section="4.1, Eq. (21)")
def ht_to_mat34(T: HT) -> Mat34:
    """The full 3x4 ``[R | p]`` of a stored transform (recovers n = o x a)."""
    return Mat34View(T.R, T.p)


@operation(section="4.1, Eq. (21)")
def ht_from_mat34(M: Mat34) -> HT:
    """The stored form (o, a, p) of a full ``[R | p]``: drops n."""
    return HTView(M.R[:, 1], M.R[:, 2], M.p)


@operation(section="3.2 and 4.1")
def qv_to_mat34(T: QV) -> Mat34:
    """The full 3x4 ``[R | p]`` of a quaternion/vector pair (q a unit quaternion)."""
    return Mat34View(_rotation_from_quat(T.q), T.p)


@operation(section="3.2 and 4.1")
def qv_from_mat34(M: Mat34) -> QV:
    """The quaternion/vector pair of a full ``[R | p]`` by Shepperd's method; robust
    for every rotation, 180 degrees included."""
    return QVView(_quat_from_rotation(M.R), M.p)


# The paper's hand-derived forms: the rewrite stage finds nothing cheaper in them
# (tests/test_natural.py runs it on every one), so builds do not spend its time on them.
CATALOGUE: dict[str, Operation] = {
    op.name: dataclasses.replace(op, search=False) for op in collect(dict(globals()))
}
