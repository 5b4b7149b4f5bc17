"""The baselines the generated kernels are timed against: vectorized numpy
codes a user would write, ``scipy.spatial.transform.Rotation`` where installed,
and the names of the hand-written C loops of ``harness.c``.

    baselines(name) -> {column: [Baseline]}   ("numpy", "scipy")
    reference_baseline(reference) -> [Baseline]   (a spec's reference as its numpy)
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

# The kernels with a hand-written loop ``hand_<kernel>`` in harness.c.
HAND = ("ht_apply", "ht_compose", "ht_inverse", "qv_apply", "qv_compose", "qv_inverse")


def _quat_mul_cols(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    s1, x1, y1, z1 = a[:, 0], a[:, 1], a[:, 2], a[:, 3]
    s2, x2, y2, z2 = b[:, 0], b[:, 1], b[:, 2], b[:, 3]
    return np.stack([
        s1 * s2 - x1 * x2 - y1 * y2 - z1 * z2,
        s1 * x2 + x1 * s2 + y1 * z2 - z1 * y2,
        s1 * y2 - x1 * z2 + y1 * s2 + z1 * x2,
        s1 * z2 + x1 * y2 - y1 * x2 + z1 * s2,
    ], axis=1)  # fmt: skip


def _rotate_cols(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    u = q[:, 1:4]
    c = np.cross(u, v)
    return v + 2.0 * (q[:, :1] * c + np.cross(u, c))


def _rotate_matrix(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Through the (N,3,3) rotation matrix, as many users do."""
    s, x, y, z = q[:, :4].T
    R = np.empty((len(q), 3, 3))
    R[:, 0, 0] = 1 - 2 * (y * y + z * z)
    R[:, 0, 1] = 2 * (x * y - s * z)
    R[:, 0, 2] = 2 * (x * z + s * y)
    R[:, 1, 0] = 2 * (x * y + s * z)
    R[:, 1, 1] = 1 - 2 * (x * x + z * z)
    R[:, 1, 2] = 2 * (y * z - s * x)
    R[:, 2, 0] = 2 * (x * z - s * y)
    R[:, 2, 1] = 2 * (y * z + s * x)
    R[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return np.einsum("nij,nj->ni", R, v)


@dataclass
class Baseline:
    label: str
    setup: Callable[[dict[str, np.ndarray]], Any]  # the kernel's inputs -> prepared data
    run: Callable[[Any], Any]


def _ht_mats(inputs: dict[str, np.ndarray]) -> tuple[np.ndarray, ...]:
    from spatialgen.references import _homogeneous

    return tuple(_homogeneous(inputs[k]) for k in inputs if inputs[k].shape[1] == 9)


def _values(x: dict[str, np.ndarray]) -> list[np.ndarray]:
    return list(x.values())


def _star(fn: Callable[..., Any], args: Sequence[Any]) -> Any:
    return fn(*args)


def _unit_rows(q: np.ndarray) -> np.ndarray:
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _qv_apply_cols(T: np.ndarray, v: np.ndarray) -> np.ndarray:
    return _rotate_cols(T, v) + T[:, 4:]


def _qv_apply_matrix(T: np.ndarray, v: np.ndarray) -> np.ndarray:
    return _rotate_matrix(T, v) + T[:, 4:]


def _qv_compose_cols(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    return np.hstack([_quat_mul_cols(A, B), _rotate_cols(A, B[:, 4:]) + A[:, 4:]])


def _qv_inverse_cols(A: np.ndarray) -> np.ndarray:
    c = A[:, :4] * np.array([1.0, -1.0, -1.0, -1.0])
    return np.hstack([c, -_rotate_cols(c, A[:, 4:])])


# kernel -> [(label, a numpy function of the kernel's input arrays, in order)]
_COLUMNWISE: dict[str, list[tuple[str, Callable[..., np.ndarray]]]] = {
    "qv_apply": [("quaternion algebra (cross)", _qv_apply_cols),
                 ("via (N,3,3) matrix", _qv_apply_matrix)],
    "qv_compose": [("quaternion algebra (cross)", _qv_compose_cols)],
    "qv_inverse": [("quaternion algebra (cross)", _qv_inverse_cols)],
    "quat_mul": [("quaternion algebra", _quat_mul_cols)],
    "quat_rotate": [("quaternion algebra (cross)", _rotate_cols)],
    "quat_normalize": [("q / norm", _unit_rows)],
}  # fmt: skip


def numpy_baselines(name: str) -> list[Baseline]:
    """Vectorized numpy codes for ``name``; [] where there are none but the reference."""
    b: list[Baseline] = []
    if name == "ht_apply":

        def setup_apply(x: dict[str, np.ndarray]) -> Any:
            (M,) = _ht_mats({"T": x["T"]})
            R, p = np.ascontiguousarray(M[:, :3, :3]), np.ascontiguousarray(M[:, :3, 3])
            v4 = np.hstack([x["v"], np.ones((len(x["v"]), 1))])
            return M, R, p, x["v"], v4, np.empty((len(M), 3)), np.empty((len(M), 4, 1))

        b.append(
            Baseline(
                "einsum (N,3,3)",
                setup_apply,
                lambda d: np.add(np.einsum("nij,nj->ni", d[1], d[3]), d[2], out=d[5]),
            )
        )
        b.append(
            Baseline(
                "matmul (N,3,3)",
                setup_apply,
                lambda d: np.add(np.matmul(d[1], d[3][:, :, None])[:, :, 0], d[2], out=d[5]),
            )
        )
        b.append(
            Baseline(
                "matmul (N,4,4)", setup_apply, lambda d: np.matmul(d[0], d[4][:, :, None], out=d[6])
            )
        )
    elif name == "ht_compose":

        def setup_compose(x: dict[str, np.ndarray]) -> Any:
            A, B = _ht_mats(x)
            return A, B, np.empty_like(A)

        b.append(Baseline("matmul (N,4,4)", setup_compose,
                          lambda d: np.matmul(d[0], d[1], out=d[2])))  # fmt: skip
        b.append(
            Baseline(
                "einsum (N,4,4)",
                setup_compose,
                lambda d: np.einsum("nij,njk->nik", d[0], d[1], out=d[2]),
            )
        )

        def setup_rp(x: dict[str, np.ndarray]) -> Any:
            A, B = _ht_mats(x)
            return (np.ascontiguousarray(A[:, :3, :3]), np.ascontiguousarray(A[:, :3, 3]),
                    np.ascontiguousarray(B[:, :3, :3]), np.ascontiguousarray(B[:, :3, 3]),
                    np.empty((len(A), 3, 3)), np.empty((len(A), 3)))  # fmt: skip

        def run_rp(d: Any) -> Any:
            np.matmul(d[0], d[2], out=d[4])
            return np.add(np.einsum("nij,nj->ni", d[0], d[3]), d[1], out=d[5])

        b.append(Baseline("matmul (N,3,3) + p", setup_rp, run_rp))
    elif name == "ht_inverse":

        def setup_inv(x: dict[str, np.ndarray]) -> Any:
            (M,) = _ht_mats(x)
            return (M, np.ascontiguousarray(M[:, :3, :3]), np.ascontiguousarray(M[:, :3, 3]),
                    np.zeros_like(M))  # fmt: skip

        def run_inv(d: Any) -> Any:
            out = d[3]
            Rt = np.swapaxes(d[1], 1, 2)
            out[:, :3, :3] = Rt
            out[:, :3, 3] = -np.einsum("nij,nj->ni", Rt, d[2])
            out[:, 3, 3] = 1.0
            return out

        b.append(Baseline("transpose + einsum (N,4,4)", setup_inv, run_inv))
        b.append(Baseline("np.linalg.inv (N,4,4)", setup_inv, lambda d: np.linalg.inv(d[0])))
    for label, fn in _COLUMNWISE.get(name, ()):
        b.append(Baseline(label, _values, functools.partial(_star, fn)))
    return b


def scipy_baselines(name: str) -> list[Baseline]:
    try:
        from scipy.spatial.transform import Rotation
    except ImportError:
        return []

    def rot(a: np.ndarray) -> Any:
        return Rotation.from_quat(a[:, [1, 2, 3, 0]])  # scipy is scalar last

    if name == "qv_apply":
        return [
            Baseline(
                "Rotation.apply",
                lambda x: (rot(x["T"]), x["T"][:, 4:], x["v"]),
                lambda d: d[0].apply(d[2]) + d[1],
            )
        ]
    if name == "quat_rotate":
        return [
            Baseline("Rotation.apply", lambda x: (rot(x["q"]), x["v"]), lambda d: d[0].apply(d[1]))
        ]
    if name == "qv_compose":
        return [
            Baseline(
                "Rotation * + apply",
                lambda x: (rot(x["A"]), rot(x["B"]), x["A"][:, 4:], x["B"][:, 4:]),
                lambda d: (d[0] * d[1], d[0].apply(d[3]) + d[2]),
            )
        ]
    if name == "quat_mul":
        return [Baseline("Rotation *", lambda x: (rot(x["q"]), rot(x["r"])), lambda d: d[0] * d[1])]
    if name == "qv_inverse":

        def run(d: Any) -> Any:
            inv = d[0].inv()
            return inv, -inv.apply(d[1])

        return [Baseline("Rotation.inv + apply", lambda x: (rot(x["A"]), x["A"][:, 4:]), run)]
    if name == "ht_apply":  # the rotation matrix as scipy holds it
        return [Baseline("Rotation.apply (from matrix)",
                         lambda x: (Rotation.from_matrix(_ht_mats({"T": x["T"]})[0][:, :3, :3]),
                                    x["T"][:, 6:], x["v"]),
                         lambda d: d[0].apply(d[2]) + d[1])]  # fmt: skip
    return []


def baselines(name: str) -> dict[str, list[Baseline]]:
    """The numpy and scipy codes for the catalogue's kernel ``name``; where numpy has
    none, the independent reference of :mod:`spatialgen.references` stands for it."""
    from spatialgen.references import REFERENCES

    numpy_codes = numpy_baselines(name) or reference_baseline(REFERENCES.get(name))
    return {"numpy": numpy_codes, "scipy": scipy_baselines(name)}


def reference_baseline(reference: object) -> list[Baseline]:
    """A numpy reference over ``(N, size)`` arrays as the numpy baseline (none for
    what is not a function of the inputs, e.g. the Puma's properties)."""
    if not callable(reference):
        return []
    return [Baseline("reference", _values, functools.partial(_star, reference))]
