"""The one sampler of valid inputs per layout, for verification, simulation and
benchmarks alike.

    sample_inputs(op, n, seed, dtype) -> {port: (n, size) array}
"""

from __future__ import annotations

import numpy as np

from spatialgen.spec import HT, QV, Mat34, Operation, Quat4, Scalar


def random_unit_quaternions(rng: np.random.Generator, n: int) -> np.ndarray:
    """Unit quaternions, uniform on the sphere, with a quarter of them within
    1e-7 of the identity and a quarter within 1e-7 of a 180-degree rotation."""
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    k = n // 4
    near = rng.normal(size=(2 * k, 4)) * 1e-7
    near[:k, 0] += 1.0  # near 0 degrees
    axes = rng.normal(size=(k, 3))
    near[k:, 1:] += axes / np.linalg.norm(axes, axis=1, keepdims=True)  # near 180 degrees
    near /= np.linalg.norm(near, axis=1, keepdims=True)
    q[: 2 * k] = near
    return q


def rotation_matrices(q: np.ndarray) -> np.ndarray:
    """(n, 3, 3) rotation matrices of unit quaternions, by Rodrigues' formula
    R = I + sin(t) K + (1 - cos(t)) K^2 on the axis-angle of each quaternion."""
    s = q[:, 0]
    v = q[:, 1:]
    sin_half = np.linalg.norm(v, axis=1)
    angle = 2.0 * np.arctan2(sin_half, s)
    axis = np.where(sin_half[:, None] > 0, v / np.where(sin_half > 0, sin_half, 1)[:, None], 0.0)
    K = np.zeros((len(q), 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -axis[:, 2], axis[:, 1], -axis[:, 0]
    K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = axis[:, 2], -axis[:, 1], axis[:, 0]
    eye = np.broadcast_to(np.eye(3), K.shape)
    return eye + np.sin(angle)[:, None, None] * K + (1 - np.cos(angle))[:, None, None] * (K @ K)


def sample_inputs(
    op: Operation, n: int, seed: int = 0, dtype: type = np.float64
) -> dict[str, np.ndarray]:
    """Random inputs of the right layouts, as C-contiguous ``(n, size)`` arrays of
    ``dtype``: rigid transforms built from random unit quaternions (some near 0
    and 180 degrees), angles in [-pi, pi], choices (``Signs``) +1 or -1 at random,
    unit axes for a Vec3 named ``k``, other vectors from N(0, 1)."""
    rng = np.random.default_rng(seed)
    out: dict[str, np.ndarray] = {}
    for port in op.inputs:
        layout = port.layout
        if layout in (QV, Quat4, HT, Mat34):
            q = random_unit_quaternions(rng, n)
            p = rng.normal(size=(n, 3))
            R = rotation_matrices(q)
            if layout == QV:
                out[port.name] = np.hstack([q, p])
            elif layout == Quat4:
                out[port.name] = q
            elif layout == HT:
                out[port.name] = np.hstack([R[:, :, 1], R[:, :, 2], p])
            else:
                out[port.name] = np.concatenate([R, p[:, :, None]], axis=2).reshape(n, 12)
        elif layout.signs:
            out[port.name] = rng.choice([-1.0, 1.0], size=(n, layout.size))
        elif layout == Scalar:
            out[port.name] = rng.uniform(-np.pi, np.pi, size=(n, 1))
        else:
            x = rng.normal(size=(n, layout.size))
            if port.name == "k" and layout.size == 3:  # the catalogue's rotation axes are unit
                x /= np.linalg.norm(x, axis=1, keepdims=True)
            out[port.name] = x
    return {k: np.ascontiguousarray(x, dtype=dtype) for k, x in out.items()}
