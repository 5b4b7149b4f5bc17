"""Why a stored-transform chain ``X <- X S`` diverges: its first-order error map.

Write the chain's matrix ``[o x a, o, a] = Q (I + D)`` with Q a rotation and D
symmetric (the antisymmetric part of an error is a rotation error, absorbed in
Q). Storing only o and a leaves three deformation numbers, ``d2 = (o.o - 1)/2``,
``d3 = (a.a - 1)/2`` and ``c = o.a / 2``; recovering ``n = o x a`` gives n the
length error ``d2 + d3`` (``|n| = |o| |a| sin`` of their angle) and makes it
orthogonal to o and a, so

    D = (d2 + d3) e1 e1^T + d2 e2 e2^T + d3 e3 e3^T + c (e2 e3^T + e3 e2^T).

Composing with an exact rotation S stores the columns o' = Q(I + D) S e2 and
a' = Q(I + D) S e3, so the new deformation is read off ``S^T D S`` along the
step's own axes (s2 = S e2, s3 = S e3):

    d2' = s2^T D s2,   d3' = s3^T D s3,   c' = s2^T D s3.

This map L_S is linear, and not an isometry: n's error ``d2 + d3`` is the sum
of the other two, and a step that turns n into the o-a plane hands that sum on.
For a uniform error (d2 = d3 = d, c = 0) the trace ``4 d`` becomes
``2 (3 - r^2) d`` with r = S[0, 0]: on average over random rotations
(E r^2 = 1/3) the factor 4/3 per step. The error of a chain grows as the
product of these maps: for random steps at the top Lyapunov exponent of the
product (:func:`random_growth`, 1.32 per step), for a fixed step
``Rot(k, phi)`` at the spectral radius of L_S, ``1 + (1 - k_x^2) phi^2 / 2 +
O(phi^3)`` (:func:`fixed_growth`; k_x is the axis component along n; the first
order term has eigenvalues 0 and +-2i k_x phi, so only the second order grows).

A full 3x3 chain has D' = S^T D S, an isometry: its error only accumulates.
A chain ``X <- S X`` never recovers its own n: o and a are only rotated, so it
does not grow either.
"""

from __future__ import annotations

import numpy as np


def error_map(S: np.ndarray) -> np.ndarray:
    """L_S as a 3x3 matrix on (d2, d3, c)."""
    cols = []
    for d2, d3, c in np.eye(3):
        D = np.array([[d2 + d3, 0.0, 0.0], [0.0, d2, c], [0.0, c, d3]])
        M = S.T @ D @ S
        cols.append([M[1, 1], M[2, 2], M[1, 2]])
    return np.array(cols).T


def rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues' rotation matrix about a (not necessarily unit) axis."""
    k = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(angle) * K + (1.0 - np.cos(angle)) * (K @ K)


def fixed_growth(axis: np.ndarray, angle: float) -> float:
    """The growth factor per step of a chain of fixed steps: the spectral radius of L_S."""
    return float(np.abs(np.linalg.eigvals(error_map(rotation(axis, angle)))).max())


def fixed_growth_series(axis: np.ndarray) -> float:
    """The coefficient ``(1 - k_x^2) / 2`` of ``phi^2`` in the fixed-step growth."""
    k = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    return float((1.0 - k[0] ** 2) / 2.0)


def random_growth(seed: int = 0, chains: int = 2000, steps: int = 300, burn: int = 50) -> float:
    """The growth factor per step under uniformly random rotations: the top Lyapunov
    exponent of products of L_S, by Monte Carlo over ``chains`` products."""
    rng = np.random.default_rng(seed)
    v = rng.normal(size=(chains, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    total = np.zeros(chains)
    for t in range(steps):
        q = rng.normal(size=(chains, 4))
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        R = quaternion_matrices(q)
        d2, d3, c = v.T
        D = np.zeros((chains, 3, 3))
        D[:, 0, 0], D[:, 1, 1], D[:, 2, 2] = d2 + d3, d2, d3
        D[:, 1, 2] = D[:, 2, 1] = c
        M = np.einsum("nji,njk,nkl->nil", R, D, R)
        v = np.stack([M[:, 1, 1], M[:, 2, 2], M[:, 1, 2]], axis=1)
        size = np.linalg.norm(v, axis=1)
        if t >= burn:
            total += np.log(size)
        v /= size[:, None]
    return float(np.exp(total.mean() / (steps - burn)))


def quaternion_matrices(q: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotation matrices of unit quaternions (N, 4), scalar first."""
    s, x, y, z = q.T
    rows = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - s * z), 2 * (x * z + s * y)],
        [2 * (x * y + s * z), 1 - 2 * (x * x + z * z), 2 * (y * z - s * x)],
        [2 * (x * z - s * y), 2 * (y * z + s * x), 1 - 2 * (x * x + y * y)],
    ]
    return np.stack([np.stack(r, axis=-1) for r in rows], axis=1)
