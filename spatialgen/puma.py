"""The Puma 560 of Section 5 (Funda & Paul 1988): forward kinematics in both
representations, and inverse kinematics with the wrist solved by quaternions.

The arm is the chain of Eq. (35), T a translation along and R a rotation about
the named axis of the moving frame::

    T(z,a1) R(z,t1) T(y,a2) R(y,t2) T(z,a3) R(y,t3) T(z,a4) T(z,a5) R(z,t4) R(y,t5) R(z,t6)

With all angles zero the arm stands vertical. A :class:`~spatialgen.geometry.Geometry`
extends the chain by a forearm offset T(x,b) after R(y,t3) (the arm as built has
one) and maps the user's joint angles q to the chain's, t_i = zero_i + direction_i q_i.
The geometry is fixed when the operations are generated (:func:`puma_operations`):
every subexpression of its numbers alone is folded to one constant, as footnote 8
of the paper assumes ("subexpressions involving the constant offsets are
precomputed off-line").

    load_geometry(name or file) -> puma_operations(geometry) -> [puma_fk_ht, puma_fk_qv, puma_ik]
                                   prefix_operation(names, geometry) -> the IK's first components
"""

from __future__ import annotations

import math
import textwrap
from collections.abc import Callable, Sequence
from typing import Any

import sympy as sp

from spatialgen.algebra import Quat, let, vec3
from spatialgen.catalogue import ht_compose, qv_compose
from spatialgen.geometry import PAPER, Geometry
from spatialgen.spec import (
    EPSILON,
    HT,
    PRECISIONS,
    QV,
    HTView,
    Layout,
    Operation,
    Port,
    Quat4,
    QVView,
    Scalar,
    Signs,
    Vec,
    operation,
)

SECTION = "5, Eqs. (35)-(39)"

WRIST_TOLERANCE: sp.Expr = 16 * sp.sqrt(EPSILON)
"""|theta5| (or |theta5 - 180 deg|), in radians, below which the wrist is singular:
16 sqrt(eps) of the working precision (2.4e-7 rad in float64, 5.5e-3 in float32).
Not a multiple of eps: on the workspace boundaries (arm stretched or folded) the
square roots of theta2, theta3 turn a rounding of eps into an error of order
sqrt(eps) in theta2 + theta3, which theta5 inherits (seen: 1.4e-8 rad at the
home pose, 2.3e-7 with the arm folded)."""

ZERO_TOLERANCE: sp.Expr = EPSILON ** sp.Rational(3, 4)
"""The most, in radians, that setting theta4 = 0 at a singular wrist may turn the
rotation: eps^(3/4) of the working precision (1.8e-12 in float64, far below the
round-trip tolerance of 1e-9; 6.5e-6 in float32). theta4 = 0 (t6 keeping t4 + t6,
or t6 - t4 near 180 deg) turns the axis of the wrist's tilt by t4, which moves the
rotation by 4 |sin(t4/2)| sin(|t5|/2) (cos(t5/2) near 180 deg), less than
2 sqrt(2) |z y - s x| of the wrist quaternion when cos t4 >= 0; it is done where
4 |z y - s x| <= eps^(3/4) and nowhere else (elsewhere the angles decompose the
pose exactly). Not a multiple of eps: an exactly singular wrist comes out tilted by
the arm's rounding (by up to sqrt(eps) on the workspace boundary, 2e-11 rad seen
near the folded elbow), and its theta4 must still be 0 where it can."""

REACH_TOLERANCE: sp.Expr = 4096 * EPSILON
"""Slack, in m^2, of the reachability tests, 4096 eps of the working precision
(9.1e-13 m^2 in float64, 4.9e-4 in float32): rounding on the workspace boundary
must not flag a pose that FK produced as unreachable."""


def tolerance(value: sp.Expr, precision: str) -> float:
    """A tolerance of this module as a number, for ``precision`` (a key of
    :data:`~spatialgen.spec.PRECISIONS`)."""
    return float(value.xreplace({EPSILON: sp.Float(PRECISIONS[precision])}))


DEFAULT = PAPER

# Eq. (35) as (kind, axis, offset name or joint index), with the forearm offset b.
CHAIN: tuple[tuple[str, str, str | int], ...] = (
    ("T", "z", "a1"), ("R", "z", 0), ("T", "y", "a2"), ("R", "y", 1), ("T", "z", "a3"),
    ("R", "y", 2), ("T", "x", "b"), ("T", "z", "a4"), ("T", "z", "a5"), ("R", "z", 3),
    ("R", "y", 4), ("R", "z", 5),
)  # fmt: skip

_AXES = {"x": (1, 0, 0), "y": (0, 1, 0), "z": (0, 0, 1)}


def _ht_factor(kind: str, axis: str, value: sp.Expr) -> HTView:
    """One factor of Eq. (35) as a stored transform (o, a, p)."""
    if kind == "T":
        return HTView(vec3([0, 1, 0]), vec3([0, 0, 1]), vec3([value * k for k in _AXES[axis]]))
    c, s = sp.cos(value), sp.sin(value)
    if axis == "z":
        return HTView(vec3([-s, c, 0]), vec3([0, 0, 1]), vec3([0, 0, 0]))
    return HTView(vec3([0, 1, 0]), vec3([s, 0, c]), vec3([0, 0, 0]))  # about y


def _qv_factor(kind: str, axis: str, value: sp.Expr) -> QVView:
    """One factor of Eq. (35) as a quaternion/vector pair."""
    if kind == "T":
        return QVView(Quat(sp.Integer(1), vec3([0, 0, 0])), vec3([value * k for k in _AXES[axis]]))
    half = value / 2
    return QVView(
        Quat(sp.cos(half), vec3([sp.sin(half) * k for k in _AXES[axis]])), vec3([0, 0, 0])
    )


def _chain(
    theta: sp.Matrix,
    g: Geometry,
    factor: Callable[[str, str, sp.Expr], HTView | QVView],
    compose: Callable[..., HTView | QVView],
) -> HTView | QVView:
    """Eq. (35) composed from the wrist inwards, ``acc = factor * acc``: the left
    operand of every product is then one sparse factor (the stored form recovers
    its n = o x a, and the quaternion rotates by it), which is cheaper than
    composing from the base outwards (HT 56 mul, 28 add; QV 63 mul, 30 add).
    The forearm offset b, which Eq. (35) lacks, is a factor only where non-zero."""
    acc: HTView | QVView | None = None
    for kind, axis, ref in reversed(CHAIN):
        if ref == "b" and g.b == 0:
            continue
        if isinstance(ref, str):
            value = sp.Float(getattr(g, ref))
        else:
            value = g.zero_rad(ref) + g.direction[ref] * theta[ref]
        f = factor(kind, axis, value)
        acc = f if acc is None else compose(f, acc)
    assert acc is not None
    return acc


def _signed(value: sp.Expr, sign: sp.Expr) -> sp.Expr:
    """``value`` if ``sign >= 0`` else ``-value``: a select, no multiplication."""
    return sp.Piecewise((value, sign >= 0), (-value, True))


def _joint(g: Geometry, i: int, t: sp.Expr, plus: float = 0.0) -> sp.Expr:
    """The user's angle q_i where ``t`` is the chain's t_i + ``plus``: one constant."""
    shift = float(g.zero_rad(i)) + plus
    return g.direction[i] * (t - shift if shift else t)


def _ik_components(pose: QVView, config: sp.Matrix, o: Geometry) -> dict[str, list[sp.Expr]]:
    """The IK solution, component by component (see :func:`puma_operations`)."""
    px, py, pz = pose.p
    shoulder, elbow, wrist = config
    # Joint 3 to the wrist centre: (b, a4 + a5), of length d at gamma from the z axis.
    d, gamma = math.hypot(o.b, o.a4 + o.a5), math.atan2(o.b, o.a4 + o.a5)
    # theta1: (px, py) is (X, a2) turned by theta1, so px^2 + py^2 = X^2 + a2^2.
    (rr,) = let([px**2 + py**2 - o.a2**2])  # X^2
    (X,) = let([_signed(sp.sqrt(sp.Max(0, rr)), shoulder)])
    (t1,) = let([sp.atan2(py, px) - sp.atan2(o.a2, X)])
    # theta2, theta3: the planar arm (X, Z) = a3 (s2, c2) + d (s, c)(t2 + t3 + gamma).
    (Z,) = let([pz - o.a1])
    (K,) = let([rr + Z**2 - (o.a3**2 + d**2)])  # 2 a3 d cos(theta3 + gamma)
    (D,) = let([(2 * o.a3 * d) ** 2 - K**2])  # (2 a3 d sin(theta3 + gamma))^2
    (S,) = let([_signed(sp.sqrt(sp.Max(0, D)), elbow)])  # 2 a3 d sin(theta3 + gamma)
    # atan2(d s3, a3 + d c3) (s3, c3 of theta3 + gamma), both arguments scaled by 2 a3 > 0.
    (t2,) = let([sp.atan2(X, Z) - sp.atan2(S, 2 * o.a3**2 + K)])
    (t3,) = let([sp.atan2(S, K)])  # theta3 + gamma
    # Eq. (36): q4 q5 q6 = q3^-1 q2^-1 q1^-1 Rw; joints 2 and 3 share the y axis.
    (h1, h23) = let([t1 / 2, (t2 + t3 - gamma) / 2])
    c1, s1, c23, s23 = let([sp.cos(h1), sp.sin(h1), sp.cos(h23), sp.sin(h23)])
    inner = Quat.from_elems(let((Quat(c1, vec3([0, 0, -s1])) * pose.q).elems()))
    qs, qx, qy, qz = let((Quat(c23, vec3([0, -s23, 0])) * inner).elems())
    # Eq. (37): cos(t5/2) = +|(s, z)|, sin(t5/2) = w |(x, y)|, w the wrist sign.
    (xy2, sz2) = let([qx**2 + qy**2, qs**2 + qz**2])
    (m,) = let([sp.Min(xy2, sz2)])  # sin^2 of half the wrist's angle from 0 or 180 deg
    tol = (WRIST_TOLERANCE / 2) ** 2
    regular = m > tol

    # A singular wrist's sign is the pose's, not the configuration's: the arm's
    # rounding tilts it about y either way (by up to sqrt(eps) on the workspace
    # boundary). Of the two exact solutions (t4, t5, t6) and (t4 + pi, -t5, t6 + pi),
    # take the one with cos t4 >= 0, w (s y + z x) >= 0: a tilt about y then gives
    # t4 = 0 (to rounding), as at the home pose, not 180 deg. The products are
    # compared, not added, and each operand selected, not multiplied by a selected
    # w, so that the arctangents wait for no more than the singular test.
    sy, zx = qs * qy, qz * qx
    ahead = sy >= -zx

    def signed(value: sp.Expr) -> sp.Expr:
        return sp.Piecewise((_signed(value, wrist), regular), (value, ahead), (-value, True))

    (t5,) = let([2 * sp.atan2(signed(sp.sqrt(xy2)), sp.sqrt(sz2))])
    # Eqs. (38)-(39): A = (t4 + t6)/2, B = (t6 - t4)/2; with sin(t5/2) < 0 the signs
    # of x and y flip, so B = atan2(w x, w y). t4 = A - B, t6 = A + B reproduce the
    # pose at every t5: near a singular wrist x, y (or s, z) are small, and B's (A's)
    # rounding, divided by them, moves the pose only multiplied by them again.
    (A, B) = let([sp.atan2(qz, qs), sp.atan2(signed(qx), signed(qy))])
    # Singular: theta4 = 0, keeping t4 + t6 = 2A (t5 near 0) or t6 - t4 = 2B (near
    # 180 deg), where that turns the rotation by less than ZERO_TOLERANCE. It turns
    # the axis of the wrist's tilt by t4, so the rotation by 4 sqrt(m) |sin(t4/2)|,
    # at most 2 sqrt(2) sqrt(m) |sin t4| as cos t4 >= 0, and |z y - s x| is
    # sqrt(m (1 - m)) |sin t4|: the test below leaves a factor sqrt(2) to spare.
    twist = sp.Abs(qz * qy - qs * qx)
    snap = sp.And(m <= tol, twist <= ZERO_TOLERANCE / 4)
    kept = sp.Piecewise((2 * A, xy2 <= sz2), (2 * B, True))
    theta4 = sp.Piecewise((0, snap), (A - B, True))
    theta6 = sp.Piecewise((kept, snap), (A + B, True))
    reachable = sp.Piecewise((1, sp.And(rr >= -REACH_TOLERANCE, D >= -REACH_TOLERANCE)), (0, True))
    singular = sp.Piecewise((0, regular), (1, True))
    return {
        "theta1": [_joint(o, 0, t1)],
        "theta2": [_joint(o, 1, t2)],
        "theta3": [_joint(o, 2, t3, gamma)],
        "wrist_quat": [qs, qx, qy, qz],
        # What the paper does not treat, charged apart: the products that give a
        # singular wrist's sign, and the product difference of the theta4 = 0 test.
        "wrist_branch": [sy, zx, twist],
        "theta5": [_joint(o, 4, t5)],
        "theta4": [_joint(o, 3, theta4)],
        "theta6": [_joint(o, 5, theta6)],
        "flags": [reachable, singular],
    }


_FK_NOTE = " The chain is Eq. (35) with T(x,b) after R(y,t3); theta is q."
_IK_NOTE = (
    " With the forearm offset b, joint 3 to the wrist centre is (b, a4 + a5), of"
    " length d = |(b, a4 + a5)| at gamma = atan2(b, a4 + a5) from the z axis, and"
    " t3 + gamma stands for t3 above (elbow = sign of sin(t3 + gamma)); the angles"
    " returned are the user's q."
)


def _built_for(g: Geometry, note: str) -> Callable[[Callable[..., object]], Callable[..., object]]:
    """Appends the geometry to a kernel's docstring (the paper's kernels keep theirs)."""

    def add(fn: Callable[..., object]) -> Callable[..., object]:
        if g != PAPER:
            text = textwrap.fill(f"Built for {g.summary()}.{note}", 80, initial_indent=" " * 8,
                                 subsequent_indent=" " * 8)  # fmt: skip
            fn.__doc__ = f"{fn.__doc__}\n\n{text}"
        return fn

    return add


def _forward(geometry: Geometry, rep: str, product: str) -> Operation:
    """``puma_fk_<rep>``: the chain of Eq. (35) as a product of ``rep`` factors."""
    factor: Callable[[str, str, Any], HTView | QVView] = _ht_factor if rep == "ht" else _qv_factor
    layout, compose = (HT, ht_compose) if rep == "ht" else (QV, qv_compose)

    def forward(theta: sp.Matrix) -> object:
        return _chain(theta, geometry, factor, compose.body)

    forward.__name__ = f"puma_fk_{rep}"
    forward.__annotations__ = {"theta": Vec(6), "return": layout}
    forward.__doc__ = (
        f"Puma 560 forward kinematics, Eq. (35), as a product of {product}, from the "
        "wrist inwards; the offsets are constants.\n"
        "        The result's position is the wrist centre."
    )
    # hand-derived, as the catalogue (and the stage's search over their trig is empty)
    return operation(section="5, Eq. (35)", search=False)(
        _built_for(geometry, _FK_NOTE)(forward))


def puma_operations(geometry: Geometry = DEFAULT) -> list[Operation]:
    """The Puma 560 operations with ``geometry`` folded in as constants.

    Args:
        geometry: the arm's lengths and joint conventions (see :mod:`spatialgen.geometry`).

    Returns:
        ``[puma_fk_ht, puma_fk_qv, puma_ik]``, declared as in the catalogue.
    """

    puma_fk_ht = _forward(geometry, "ht", "stored homogeneous\n        transforms (Eq. 24)")
    puma_fk_qv = _forward(geometry, "qv", "quaternion/vector\n        pairs (Eq. 26)")

    @operation(section=SECTION, outputs={"theta": Vec(6), "flags": Vec(2)}, search=False)
    @_built_for(geometry, _IK_NOTE)
    def puma_ik(pose: QV, config: Signs(3)) -> tuple[sp.Matrix, sp.Matrix]:  # type: ignore[valid-type]
        """Puma 560 inverse kinematics: the joint angles of a wrist pose.

        pose is the wrist's orientation quaternion (unit) and the wrist centre.
        config = [shoulder, elbow, wrist], each +1 or -1, picks one of the 8
        solutions (the Python forms refuse any other value; C reads >= 0 as +1):
        shoulder = sign of X = a3 sin t2 + d sin(t2 + t3), the reach of the wrist
        centre along x after joint 1 (d = a4 + a5); elbow = sign of sin t3;
        wrist = sign of sin t5 (Eq. 37).

        theta1..theta3 (the paper omits them; derived for Eq. 35): the wrist
        centre is p = (0, 0, a1) + Rz(t1) (X, a2, Z) with Z = a3 cos t2 + d cos(t2 + t3),
        so X = +-sqrt(px^2 + py^2 - a2^2), t1 = atan2(py, px) - atan2(a2, X),
        Z = pz - a1. With K = X^2 + Z^2 - a3^2 - d^2 = 2 a3 d cos t3 and
        S = +-sqrt((2 a3 d)^2 - K^2) = 2 a3 d sin t3: t3 = atan2(S, K),
        t2 = atan2(X, Z) - atan2(S, 2 a3^2 + K). theta4..theta6 by Eqs. (36)-(39)
        with two-argument arctangents: A = atan2(z, s), B = atan2(w x, w y) (w the
        wrist sign), t4 = A - B, t6 = A + B, t5 = 2 atan2(w |(x, y)|, |(s, z)|).
        Angles are not wrapped: each is a sum of arctangents, in (-2 pi, 2 pi).
        The quaternion is taken as unit; the angles do not depend on its norm
        (every arctangent has two arguments of the same scale), the singular test does.

        flags = [reachable, wrist singular], 1.0 or 0.0. Wrist singular when
        |t5| or |t5 - 180 deg| is below 16 sqrt(eps) rad (eps of the working precision:
        2.4e-7 rad in float64, 5.5e-3 in float32). A singular wrist's sign is the
        pose's, not the configuration's: of the two solutions (t4, t5, t6) and
        (t4 + 180 deg, -t5, t6 + 180 deg) it takes the one with cos t4 >= 0
        (w (s y + z x) >= 0). It has t4 = 0, t6 carrying t4 + t6 (t5 near 0) or
        t6 - t4 (t5 near 180 deg), where that turns the rotation by less than
        eps^(3/4) (1.8e-12 rad in float64, 6.5e-6 in float32), that is where
        4 |z y - s x| <= eps^(3/4): at the home pose and at exactly singular
        wrists (but near the folded elbow, where the arm loses digits). Elsewhere
        t4 = A - B and t6 = A + B, which reproduce the pose at any t5.
        Unreachable (the wrist centre beyond the arm, inside its folded reach, or
        inside the cylinder of radius a2 about the first axis): the square roots'
        arguments are clamped at 0, so the outputs are finite: the arm stretched
        or folded towards the target, X = 0 inside the cylinder."""
        c = _ik_components(pose, config, geometry)
        theta = [c["theta1"], c["theta2"], c["theta3"], c["theta4"], c["theta5"], c["theta6"]]
        return sp.Matrix([e for part in theta for e in part]), sp.Matrix(c["flags"])

    return [puma_fk_ht, puma_fk_qv, puma_ik]


# The paper's rows, in its order, each with the IK components it covers.
IK_ROWS: tuple[tuple[str, str], ...] = (
    ("theta1", "theta1"),
    ("theta2", "theta2"),
    ("theta3", "theta3"),
    ("wrist quaternion [s, <x, y, z>], Eq. (36)", "wrist_quat"),
    ("singular wrist: its sign, the theta4 = 0 test (not in the paper)", "wrist_branch"),
    ("theta4", "theta4"),
    ("theta5", "theta5"),
    ("theta6", "theta6"),
    ("flags (reachable, singular)", "flags"),
)

# Components are charged in this order: each is charged what it adds to those
# before it. The singular wrist's sign and theta4 = 0 test come before the angles
# that use them, so that the paper's rows are charged what the paper computes.
# theta5 precedes theta4 because theta4 reuses the sums of squares of theta5, as
# in the paper's table.
CHARGE_ORDER = (
    "theta1", "theta2", "theta3", "wrist_quat", "wrist_branch", "theta5", "theta4", "theta6",
    "flags",
)  # fmt: skip


def prefix_operation(names: Sequence[str], geometry: Geometry) -> Operation:
    """An operation with the inputs of ``puma_ik`` whose outputs are the named components."""
    layouts: dict[str, Layout] = {"wrist_quat": Quat4, "wrist_branch": Vec(3), "flags": Vec(2)}
    outs = tuple(Port(n, layouts.get(n, Scalar)) for n in names)

    def body(pose: QVView, config: sp.Matrix) -> tuple[list[sp.Expr], ...] | list[sp.Expr]:
        c = _ik_components(pose, config, geometry)
        parts = tuple(c[n] for n in names)
        return parts if len(parts) > 1 else parts[0]

    ins = (Port("pose", QV), Port("config", Signs(3)))
    return Operation(f"puma_ik_{len(names)}", ins, outs, body)
