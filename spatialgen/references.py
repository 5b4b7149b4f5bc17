"""Independent numpy references for every catalogue operation, vectorized over N.

Each reference takes the operation's inputs as ``(N, size)`` float64 arrays in
the catalogue's layouts and returns its output as an ``(N, size)`` array. They
are written from the definitions, deliberately not from the sympy specs of
:mod:`spatialgen.catalogue`, so that an agreement between the two means
something:

* homogeneous transforms are 4x4 matrices (n = o x a filled in), composed with
  ``np.matmul`` and inverted with ``np.linalg.inv``;
* the Hamilton product is the left-multiplication matrix ``L(q) @ r``, and a
  rotation is the sandwich ``L(q) R(conj q) [0, v]``;
* axis-angle goes through Rodrigues' formula;
* the HT normalization is the paper's five steps (Sec. 4.2.4) with ``np.cross``;
* a matrix becomes a quaternion by the eigenvector method (Bar-Itzhack 2000):
  the eigenvector of the largest eigenvalue of a symmetric 4x4 ``K``;
* the scaled variants (``*_scaled``) normalize in numpy's extended precision
  (``longdouble``, 15 exponent bits on x86-64), where the square of any double
  neither overflows nor underflows, instead of dividing by a largest component.

    REFERENCES: {kernel name: reference function}
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from spatialgen.geometry import Geometry
from spatialgen.samples import rotation_matrices

Array = np.ndarray
Reference = Callable[..., Array]


# ---- building blocks --------------------------------------------------------------------------


def _homogeneous(T: Array) -> Array:
    """(N, 4, 4) matrices ``[n o a p; 0 0 0 1]`` of stored transforms, n = o x a."""
    o, a, p = T[:, 0:3], T[:, 3:6], T[:, 6:9]
    M = np.zeros((len(T), 4, 4))
    M[:, :3, 0] = np.cross(o, a)
    M[:, :3, 1] = o
    M[:, :3, 2] = a
    M[:, :3, 3] = p
    M[:, 3, 3] = 1.0
    return M


def _stored(M: Array) -> Array:
    """The stored form (o, a, p) of (N, 4, 4) or (N, 3, 4) transforms: n is dropped."""
    return np.hstack([M[:, :3, 1], M[:, :3, 2], M[:, :3, 3]])


def _rigid(R: Array, p: Array) -> Array:
    """(N, 4, 4) homogeneous matrices of rotations R (N, 3, 3) and translations p (N, 3)."""
    M = np.zeros((len(R), 4, 4))
    M[:, :3, :3] = R
    M[:, :3, 3] = p
    M[:, 3, 3] = 1.0
    return M


def _left(q: Array) -> Array:
    """(N, 4, 4) matrices L(q) with ``q * r = L(q) r`` (Hamilton, scalar first)."""
    s, x, y, z = q.T
    return np.stack(
        [
            np.stack([s, -x, -y, -z], axis=-1),
            np.stack([x, s, -z, y], axis=-1),
            np.stack([y, z, s, -x], axis=-1),
            np.stack([z, -y, x, s], axis=-1),
        ],
        axis=1,
    )


def _right(r: Array) -> Array:
    """(N, 4, 4) matrices R(r) with ``q * r = R(r) q``."""
    s, x, y, z = r.T
    return np.stack(
        [
            np.stack([s, -x, -y, -z], axis=-1),
            np.stack([x, s, z, -y], axis=-1),
            np.stack([y, -z, s, x], axis=-1),
            np.stack([z, y, -x, s], axis=-1),
        ],
        axis=1,
    )


def _conj(q: Array) -> Array:
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def _sandwich(q: Array, v: Array) -> Array:
    """``q [0, v] conj(q)`` as one 4x4 product per case; for a unit q, the rotated v."""
    pure = np.hstack([np.zeros((len(v), 1)), v])
    return np.einsum("nij,nj->ni", _left(q) @ _right(_conj(q)), pure)[:, 1:]


def _unit(x: Array) -> Array:
    """Rows scaled to unit length (a zero row gives NaN, as in the kernels)."""
    return x / np.linalg.norm(x, axis=1, keepdims=True)


def _rodrigues(k: Array, theta: Array) -> Array:
    """(N, 3, 3) ``I + sin(t) K + (1 - cos(t)) K^2``, K the cross-product matrix of k."""
    kx, ky, kz = k.T
    zero = np.zeros_like(kx)
    K = np.stack(
        [
            np.stack([zero, -kz, ky], axis=-1),
            np.stack([kz, zero, -kx], axis=-1),
            np.stack([-ky, kx, zero], axis=-1),
        ],
        axis=1,
    )
    t = theta.reshape(-1, 1, 1)
    return np.eye(3) + np.sin(t) * K + (1.0 - np.cos(t)) * (K @ K)


def _quat_from_matrix(r: Array) -> Array:
    """Unit quaternions ``[s, x, y, z]`` of rotation matrices (N, 3, 3), by the
    eigenvector method; of q and -q, the one whose largest-magnitude component is
    positive (the catalogue's convention)."""
    # 3 K = 4 q q^T - I for an exact rotation, so q is the eigenvector of eigenvalue 1
    # and the other three are -1/3: a wide gap, hence an accurate eigenvector.
    K = np.stack(
        [
            np.stack(
                [r[:, 0, 0] + r[:, 1, 1] + r[:, 2, 2], r[:, 2, 1] - r[:, 1, 2],
                 r[:, 0, 2] - r[:, 2, 0], r[:, 1, 0] - r[:, 0, 1]], axis=-1),
            np.stack(
                [r[:, 2, 1] - r[:, 1, 2], r[:, 0, 0] - r[:, 1, 1] - r[:, 2, 2],
                 r[:, 0, 1] + r[:, 1, 0], r[:, 0, 2] + r[:, 2, 0]], axis=-1),
            np.stack(
                [r[:, 0, 2] - r[:, 2, 0], r[:, 0, 1] + r[:, 1, 0],
                 r[:, 1, 1] - r[:, 0, 0] - r[:, 2, 2], r[:, 1, 2] + r[:, 2, 1]], axis=-1),
            np.stack(
                [r[:, 1, 0] - r[:, 0, 1], r[:, 0, 2] + r[:, 2, 0],
                 r[:, 1, 2] + r[:, 2, 1], r[:, 2, 2] - r[:, 0, 0] - r[:, 1, 1]], axis=-1),
        ],
        axis=1,
    ) / 3.0  # fmt: skip
    _, vectors = np.linalg.eigh(K)
    q = vectors[:, :, -1]  # eigenvalues come in ascending order
    big = q[np.arange(len(q)), np.argmax(np.abs(q), axis=1)]
    return q * np.sign(big)[:, None]


def _five_step(T: Array) -> Array:
    """The paper's renormalization of a stored transform, Sec. 4.2.4."""
    o, a, p = T[:, 0:3], T[:, 3:6], T[:, 6:9]
    n = np.cross(o, a)  # 1. the o-a plane is taken as right
    a1 = np.cross(n, o)  # 2. a first correction to a
    a2 = a + a1  # 3. the final correction to a
    o1 = np.cross(a2, n)  # 4. the new approximation for o
    return np.hstack([_unit(o1), _unit(a2), p])  # 5. unit vectors


def _unit_wide(x: Array) -> Array:
    """Rows to unit length in extended precision, rounded back to float64."""
    w = x.astype(np.longdouble)
    with np.errstate(invalid="ignore", divide="ignore"):
        return (w / np.sqrt(np.sum(w * w, axis=1, keepdims=True))).astype(np.float64)


def _five_step_scaled(T: Array) -> Array:
    """The five steps on (o, a) over its largest |component|, in extended precision;
    a' NaN where o' is (o parallel to a: no direction)."""
    w = T[:, 0:6].astype(np.longdouble)
    with np.errstate(invalid="ignore", divide="ignore"):
        w = w / np.max(np.abs(w), axis=1, keepdims=True)
        o, a = w[:, 0:3], w[:, 3:6]
        n = np.cross(o, a)
        a2 = a + np.cross(n, o)
        o_unit, a_unit = _unit_wide(np.cross(a2, n)), _unit_wide(a2)
    a_unit[np.isnan(o_unit).any(axis=1)] = np.nan
    return np.hstack([o_unit, a_unit, T[:, 6:9]])


def _qv_matrix(A: Array) -> Array:
    """(N, 4, 4) homogeneous matrices of quaternion/vector pairs (q a unit quaternion)."""
    return _rigid(rotation_matrices(A[:, 0:4]), A[:, 4:7])


# ---- the references, one per catalogue operation ----------------------------------------------


def ht_apply(T: Array, v: Array) -> Array:
    """``M [v; 1]`` with M the 4x4 matrix of T."""
    v1 = np.hstack([v, np.ones((len(v), 1))])
    return np.einsum("nij,nj->ni", _homogeneous(T), v1)[:, :3]


def ht_compose(T: Array, U: Array) -> Array:
    """The 4x4 product ``M_T M_U``, stored."""
    return _stored(_homogeneous(T) @ _homogeneous(U))


def ht_inverse(T: Array) -> Array:
    """The 4x4 matrix inverse of T, stored."""
    return _stored(np.linalg.inv(_homogeneous(T)))


def ht_normalize(T: Array) -> Array:
    """The five-step procedure of Sec. 4.2.4."""
    return _five_step(T)


def quat_rotate(q: Array, v: Array) -> Array:
    """``q [0, v] conj(q)`` as a 4x4 product."""
    return _sandwich(q, v)


def quat_mul(q: Array, r: Array) -> Array:
    """``L(q) r``."""
    return np.einsum("nij,nj->ni", _left(q), r)


def quat_normalize(q: Array) -> Array:
    return _unit(q)


def qv_apply(T: Array, v: Array) -> Array:
    return _sandwich(T[:, 0:4], v) + T[:, 4:7]


def qv_compose(A: Array, B: Array) -> Array:
    """``L(q_A) q_B`` and the translation of the 4x4 product ``M_A M_B``."""
    p = (_qv_matrix(A) @ _qv_matrix(B))[:, :3, 3]
    return np.hstack([quat_mul(A[:, 0:4], B[:, 0:4]), p])


def qv_inverse(A: Array) -> Array:
    """``conj(q)`` and the translation of the 4x4 matrix inverse."""
    p = np.linalg.inv(_qv_matrix(A))[:, :3, 3]
    return np.hstack([_conj(A[:, 0:4]), p])


def _qv_unit(A: Array) -> Array:
    return np.hstack([_unit(A[:, 0:4]), A[:, 4:7]])


def ht_normalize_scaled(T: Array) -> Array:
    return _five_step_scaled(T)


def quat_normalize_scaled(q: Array) -> Array:
    return _unit_wide(q)


def _qv_unit_wide(A: Array) -> Array:
    return np.hstack([_unit_wide(A[:, 0:4]), A[:, 4:7]])


def ht_from_axis_angle(k: Array, theta: Array) -> Array:
    """Rodrigues' matrix, stored with no translation (k a unit axis)."""
    R = _rodrigues(k, theta[:, 0])
    return _stored(_rigid(R, np.zeros((len(k), 3))))


def quat_from_axis_angle(k: Array, theta: Array) -> Array:
    """The quaternion of Rodrigues' matrix, of q and -q the one with ``s >= 0``
    (its scalar is cos(theta/2), non-negative for theta in [-pi, pi])."""
    q = _quat_from_matrix(_rodrigues(k, theta[:, 0]))
    return q * np.where(q[:, 0] < 0, -1.0, 1.0)[:, None]


def ht_from_qv(T: Array) -> Array:
    return _stored(_qv_matrix(T))


def qv_from_ht(T: Array) -> Array:
    return np.hstack([_quat_from_matrix(_homogeneous(T)[:, :3, :3]), T[:, 6:9]])


def ht_to_mat34(T: Array) -> Array:
    return _homogeneous(T)[:, :3, :].reshape(len(T), 12)


def ht_from_mat34(M: Array) -> Array:
    return _stored(M.reshape(len(M), 3, 4))


def qv_to_mat34(T: Array) -> Array:
    return _qv_matrix(T)[:, :3, :].reshape(len(T), 12)


def qv_from_mat34(M: Array) -> Array:
    M = M.reshape(len(M), 3, 4)
    return np.hstack([_quat_from_matrix(M[:, :, :3]), M[:, :, 3]])


def _normalized(
    apply: Reference, compose: Reference, inverse: Reference, normalize: Reference, suffix: str = ""
) -> dict[str, Reference]:
    """The ``*_normalized{suffix}`` references of one representation, ``normalize``
    renormalizing its operator: apply and inverse normalize their operand first,
    compose normalizes its result."""

    def apply_normalized(T: Array, v: Array) -> Array:
        return apply(normalize(T), v)

    def compose_normalized(A: Array, B: Array) -> Array:
        return normalize(compose(A, B))

    def inverse_normalized(A: Array) -> Array:
        return inverse(normalize(A))

    made: tuple[Reference, ...] = (apply_normalized, compose_normalized, inverse_normalized)
    return {f"{base.__name__}_normalized{suffix}": f
            for base, f in zip((apply, compose, inverse), made, strict=True)}  # fmt: skip


def _named(*refs: Reference) -> dict[str, Reference]:
    return {f.__name__: f for f in refs}


REFERENCES: dict[str, Reference] = {
    **_named(ht_apply, ht_compose, ht_inverse, ht_normalize),
    **_normalized(ht_apply, ht_compose, ht_inverse, _five_step),
    **_named(quat_rotate, quat_mul, quat_normalize, qv_apply, qv_compose, qv_inverse),
    **_normalized(qv_apply, qv_compose, qv_inverse, _qv_unit),
    **_named(ht_from_axis_angle, quat_from_axis_angle, ht_from_qv, qv_from_ht, ht_to_mat34,
             ht_from_mat34, qv_to_mat34, qv_from_mat34, ht_normalize_scaled),
    **_normalized(ht_apply, ht_compose, ht_inverse, _five_step_scaled, "_scaled"),
    **_named(quat_normalize_scaled),
    **_normalized(qv_apply, qv_compose, qv_inverse, _qv_unit_wide, "_scaled"),
}  # fmt: skip


# ---- the Puma 560 (Sec. 5): properties, since a quaternion's sign and an angle's
# turn are not fixed by the pose ------------------------------------------------------


@dataclass(frozen=True)
class Property:
    """A check of an operation's outputs where no single right output exists:
    ``sample(n, rng)`` draws valid inputs, ``error(inputs, outputs)`` gives each
    case's error, which must stay within ``tolerance[precision]``."""

    sample: Callable[[int, np.random.Generator], dict[str, Array]]
    error: Callable[[dict[str, Array], dict[str, Array]], Array]
    tolerance: dict[str, float]


def _translation(axis: int, d: float, n: int) -> Array:
    m = np.tile(np.eye(4), (n, 1, 1))
    m[:, axis, 3] = d
    return m


def _rotation(axis: int, t: Array) -> Array:
    """Right-handed rotation by angles t about axis 1 (y) or 2 (z)."""
    m = np.tile(np.eye(4), (len(t), 1, 1))
    c, s = np.cos(t), np.sin(t)
    i, j = (2, 0) if axis == 1 else (0, 1)  # y: z -> x;  z: x -> y
    m[:, i, i], m[:, i, j], m[:, j, i], m[:, j, j] = c, -s, s, c
    return m


def chain_angles(q: Array, o: Geometry) -> Array:
    """The angles of Eq. (35) of the user's joint angles q, (N, 6)."""
    return np.radians(np.asarray(o.zero)) + np.asarray(o.direction) * q


def puma_fk(q: Array, o: Geometry) -> Array:
    """Eq. (35) with the forearm offset b as a product of 4x4 matrices, shape (N, 4, 4)."""
    n = len(q)
    theta = chain_angles(q, o)
    x, y, z = 0, 1, 2
    factors = [
        _translation(z, o.a1, n), _rotation(z, theta[:, 0]), _translation(y, o.a2, n),
        _rotation(y, theta[:, 1]), _translation(z, o.a3, n), _rotation(y, theta[:, 2]),
        _translation(x, o.b, n), _translation(z, o.a4, n), _translation(z, o.a5, n),
        _rotation(z, theta[:, 3]), _rotation(y, theta[:, 4]), _rotation(z, theta[:, 5]),
    ]  # fmt: skip
    m = factors[0]
    for f in factors[1:]:
        m = m @ f
    return m


def puma_configuration(q: Array, o: Geometry) -> Array:
    """(shoulder, elbow, wrist) signs of joint vectors, as puma_ik defines them (+1 at 0)."""
    theta = chain_angles(q, o)
    t2, t23 = theta[:, 1], theta[:, 1] + theta[:, 2]
    d = o.a4 + o.a5
    reach = o.a3 * np.sin(t2) + o.b * np.cos(t23) + d * np.sin(t23)
    elbow = np.sin(theta[:, 2] + np.arctan2(o.b, d))
    return np.where(np.stack([reach, elbow, np.sin(theta[:, 4])], 1) < 0, -1.0, 1.0)


def _theta(n: int, rng: np.random.Generator) -> dict[str, Array]:
    return {"theta": rng.uniform(-np.pi, np.pi, size=(n, 6))}


def _fk_ht_error(o: Geometry) -> Callable[[dict[str, Array], dict[str, Array]], Array]:
    def error(inputs: dict[str, Array], outputs: dict[str, Array]) -> Array:
        m = puma_fk(inputs["theta"].astype(np.float64), o)
        want = np.concatenate([m[:, :3, 1], m[:, :3, 2], m[:, :3, 3]], axis=1)
        return np.max(np.abs(outputs["out"] - want), axis=1)

    return error


def _fk_qv_error(o: Geometry) -> Callable[[dict[str, Array], dict[str, Array]], Array]:
    def error(inputs: dict[str, Array], outputs: dict[str, Array]) -> Array:
        m = puma_fk(inputs["theta"].astype(np.float64), o)
        qv = outputs["out"].astype(np.float64)
        # rotation_matrices reads the angle and axis of q, whatever its norm: so the norm
        # is checked on its own
        unit = np.abs(np.linalg.norm(qv[:, :4], axis=1) - 1.0)
        rot = np.abs(rotation_matrices(qv[:, :4]) - m[:, :3, :3]).max(axis=(1, 2))
        return np.maximum.reduce([unit, rot, np.abs(qv[:, 4:] - m[:, :3, 3]).max(axis=1)])

    return error


def _ik_sample(o: Geometry) -> Callable[[int, np.random.Generator], dict[str, Array]]:
    def sample(n: int, rng: np.random.Generator) -> dict[str, Array]:
        theta = rng.uniform(-np.pi, np.pi, size=(n, 6))
        m = puma_fk(theta, o)
        pose = np.concatenate([_quat_from_matrix(m[:, :3, :3]), m[:, :3, 3]], axis=1)
        return {"pose": pose, "config": puma_configuration(theta, o)}

    return sample


def _ik_error(o: Geometry) -> Callable[[dict[str, Array], dict[str, Array]], Array]:
    """How far the pose of the returned joint angles is from the pose asked for (every
    pose sampled is reachable, so a reachable flag of 0 is an infinite error)."""

    def error(inputs: dict[str, Array], outputs: dict[str, Array]) -> Array:
        pose = inputs["pose"].astype(np.float64)
        m = puma_fk(outputs["theta"].astype(np.float64), o)
        rot = np.abs(m[:, :3, :3] - rotation_matrices(pose[:, :4])).max(axis=(1, 2))
        err = np.maximum(rot, np.abs(m[:, :3, 3] - pose[:, 4:]).max(axis=1))
        return np.where(outputs["flags"][:, 0] == 1.0, err, np.inf)

    return error


def puma_properties(o: Geometry) -> dict[str, Property]:
    """The checks of the Puma kernels built for geometry ``o``: FK against the 4x4
    chain, IK by the pose its angles reach (in the configuration asked for)."""
    fk_tol = {"float64": 1e-12, "float32": 2e-5}
    return {
        "puma_fk_ht": Property(_theta, _fk_ht_error(o), fk_tol),
        "puma_fk_qv": Property(_theta, _fk_qv_error(o), fk_tol),
        # float32: near the folded elbow the IK loses digits (see puma_ik)
        "puma_ik": Property(_ik_sample(o), _ik_error(o), {"float64": 1e-9, "float32": 5e-2}),
    }
