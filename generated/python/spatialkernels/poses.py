# Copied by spatialgen from spatialgen/runtime/poses.py.
# Do not edit: change the original and run `spatialgen build`.
"""Poses to and from what the rest of the ecosystem holds them in: ``(..., 4, 4)``
and ``(..., 3, 4)`` matrices ``[R | p]``, quaternions in either order, and
scipy's ``Rotation`` and ``RigidTransform`` (scipy optional).

    from_matrix(M, layout="qv")            (..., 4, 4) or (..., 3, 4) -> (..., 7) or (..., 9)
    to_matrix(T, layout="qv", rows=4)      (..., 7) or (..., 9) -> (..., rows, 4)
    qv_from_quat(quat, p, scalar_first=)   (..., 4) [+ (..., 3)] -> (..., 7)
    qv_to_quat(T, scalar_first=)           (..., 7) -> ((..., 4), (..., 3))
    from_scipy(obj, layout="qv")           Rotation or RigidTransform -> (..., 7) or (..., 9)
    to_scipy(T, layout="qv")               -> RigidTransform;  to_rotation(T, layout) -> Rotation

``layout`` is ``"qv"`` (``[s, x, y, z, px, py, pz]``) or ``"ht"`` (``[o, a, p]``).
The quaternion order is always said (``scalar_first=True`` for ``[s, x, y, z]``,
``False`` for scipy's and ROS's ``[x, y, z, s]``): a wrong guess is a wrong rotation,
not an error. Every conversion is batched (the gufuncs of ``batch``), keeps float32
as float32 (other dtypes become float64), and broadcasts over leading axes; scipy's
objects hold float64.
"""

from typing import Any

import numpy as np

from . import batch  # type: ignore[attr-defined] # a module of the generated package

SIZES = {"qv": 7, "ht": 9}


def _real(x: Any, what: str) -> np.ndarray:
    """``x`` as a float32 or float64 array (anything else as float64)."""
    a = np.asarray(x)
    if a.dtype not in (np.float32, np.float64):
        if not (np.issubdtype(a.dtype, np.number) or a.dtype == bool):
            raise TypeError(f"{what} has dtype {a.dtype}; expected numbers")
        a = a.astype(np.float64)
    return a


def _pose(T: Any, layout: str, what: str) -> np.ndarray:
    if layout not in SIZES:
        raise ValueError(f"layout is {layout!r}; expected 'qv' or 'ht'")
    T = _real(T, what)
    if T.ndim < 1 or T.shape[-1] != SIZES[layout]:
        raise ValueError(
            f"{what} has shape {T.shape}; expected (..., {SIZES[layout]}) for layout {layout!r}"
        )
    return T


def from_matrix(M: Any, layout: str = "qv") -> np.ndarray:
    """Rigid transforms ``[R | p]`` of shape ``(..., 4, 4)`` or ``(..., 3, 4)`` (any
    order or strides) as ``(..., 7)`` QV or ``(..., 9)`` HT poses; R must be a rotation."""
    M = _real(M, "M")
    if M.ndim < 2 or M.shape[-2:] not in ((4, 4), (3, 4)):
        raise ValueError(f"M has shape {M.shape}; expected (..., 4, 4) or (..., 3, 4)")
    if layout not in SIZES:
        raise ValueError(f"layout is {layout!r}; expected 'qv' or 'ht'")
    rows = M[..., :3, :].reshape(*M.shape[:-2], 12)  # Mat34, row-major
    return getattr(batch, f"{layout}_from_mat34")(rows)


def to_matrix(T: Any, layout: str = "qv", rows: int = 4) -> np.ndarray:
    """Poses ``(..., 7)`` QV or ``(..., 9)`` HT as ``(..., 4, 4)`` matrices (``rows=3``:
    ``(..., 3, 4)``), C order."""
    T = _pose(T, layout, "T")
    if rows not in (3, 4):
        raise ValueError(f"rows is {rows!r}; expected 3 or 4")
    out = np.empty((*T.shape[:-1], rows, 4), dtype=T.dtype)
    if rows == 4:
        out[..., 3, :] = (0.0, 0.0, 0.0, 1.0)
    # the first three rows of a C-order matrix are one Mat34: a view, written in place
    getattr(batch, f"{layout}_to_mat34")(T, out=out[..., :3, :].reshape(*T.shape[:-1], 12))
    return out


def qv_from_quat(quat: Any, p: Any = None, *, scalar_first: bool) -> np.ndarray:
    """QV poses ``(..., 7)`` from unit quaternions ``(..., 4)`` in the order said and
    translations ``(..., 3)`` (default zero); both broadcast."""
    q = _real(quat, "quat")
    if q.ndim < 1 or q.shape[-1] != 4:
        raise ValueError(f"quat has shape {q.shape}; expected (..., 4)")
    p = np.zeros(3, q.dtype) if p is None else _real(p, "p")
    if p.ndim < 1 or p.shape[-1] != 3:
        raise ValueError(f"p has shape {p.shape}; expected (..., 3)")
    lead = np.broadcast_shapes(q.shape[:-1], p.shape[:-1])
    q, p = np.broadcast_to(q, (*lead, 4)), np.broadcast_to(p, (*lead, 3))
    s, v = (q[..., :1], q[..., 1:]) if scalar_first else (q[..., 3:], q[..., :3])
    return np.concatenate([s, v, p], axis=-1, dtype=np.result_type(q, p))


def qv_to_quat(T: Any, *, scalar_first: bool) -> tuple[np.ndarray, np.ndarray]:
    """``(quat, p)`` of QV poses ``(..., 7)``: quaternions ``(..., 4)`` in the order
    said and translations ``(..., 3)`` (copies)."""
    T = _pose(T, "qv", "T")
    q = T[..., :4] if scalar_first else np.concatenate([T[..., 1:4], T[..., :1]], axis=-1)
    return q.copy(), T[..., 4:].copy()


def _scipy() -> Any:
    try:
        from scipy.spatial import transform
    except ImportError:
        raise ImportError("scipy is needed for this conversion: pip install scipy") from None
    return transform


def from_scipy(obj: Any, layout: str = "qv") -> np.ndarray:
    """A scipy ``Rotation`` (a pose with p = 0) or ``RigidTransform``, single or
    batched, as ``(..., 7)`` QV or ``(..., 9)`` HT float64 poses."""
    transform = _scipy()
    if isinstance(obj, transform.Rotation):
        qv = qv_from_quat(obj.as_quat(), scalar_first=False)
        return qv if layout == "qv" else from_matrix(to_matrix(qv), layout)
    rigid = getattr(transform, "RigidTransform", None)
    if rigid is not None and isinstance(obj, rigid):
        return from_matrix(obj.as_matrix(), layout)
    raise TypeError(f"{type(obj).__name__} is not a scipy Rotation or RigidTransform")


def to_scipy(T: Any, layout: str = "qv") -> Any:
    """Poses ``(..., 7)`` QV or ``(..., 9)`` HT as one scipy ``RigidTransform``
    (scipy 1.16 or newer)."""
    rigid = getattr(_scipy(), "RigidTransform", None)
    if rigid is None:
        raise ImportError("scipy.spatial.transform.RigidTransform needs scipy 1.16 or newer")
    return rigid.from_matrix(to_matrix(T, layout).astype(np.float64))


def to_rotation(T: Any, layout: str = "qv") -> Any:
    """The rotations of poses ``(..., 7)`` QV or ``(..., 9)`` HT as one scipy ``Rotation``."""
    rotation = _scipy().Rotation
    if layout == "qv":
        return rotation.from_quat(qv_to_quat(T, scalar_first=False)[0].astype(np.float64))
    return rotation.from_matrix(to_matrix(T, layout, rows=3)[..., :3].astype(np.float64))
