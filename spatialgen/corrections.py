# mypy: disable-error-code="valid-type, attr-defined"
# (operation declarations annotate with Layout values, as the catalogue does)
"""Square-root-free renormalizations: one Newton step toward the nearest unit operator.

Both are one step of the Newton-Schulz (Bjorck-Bowie) iteration
``X <- X (3 I - X^T X) / 2``, which converges quadratically to the orthonormal
polar factor of X, the orthonormal operator nearest to X (in the Frobenius norm)
with the same column space:

* a quaternion, X = q (4 x 1): ``q <- q (3 - |q|^2) / 2``. With ``|q|^2 = 1 + e``
  the result has ``|q'|^2 - 1 = -(3 e^2 - e^3) / 4``; it converges to ``q / |q|``,
  the rotation unchanged (Eq. 33 without its square root and divisions).
* a stored frame, X = [o a] (3 x 2), with ``e = o.a``:
  ``o' = o (3 - o.o) / 2 - (e / 2) a`` and ``a' = a (3 - a.a) / 2 - (e / 2) o``.
  The error of ``X^T X - I`` goes from ``E`` to ``-(3/4) E^2 + O(E^3)``; it
  converges to the polar factor of [o a]: the o-a plane is kept (the paper's
  assumption, Sec. 4.2.4), the correction is split symmetrically between o and a,
  and n = o x a follows. The paper's five steps land on the same pair to first
  order (both remove the symmetric part of the error and keep the plane).

One step is enough where the operator is renormalized before its error is large
(``spatialgen.drift`` measures how often that must be): an error ``E`` becomes
``E^2``, below rounding for ``E < 1e-8`` in float64.
"""

from __future__ import annotations

import numpy as np

from spatialgen.algebra import Quat, dot, let
from spatialgen.spec import HT, HTView, Operation, Quat4, collect, operation


def _quat_reference(q: np.ndarray) -> np.ndarray:
    # The Newton step for 1/sqrt(|q|^2), written as q - q (|q|^2 - 1) / 2.
    defect = np.einsum("ni,ni->n", q, q) - 1.0
    return q - 0.5 * defect[:, None] * q


def _ht_reference(T: np.ndarray) -> np.ndarray:
    # The Newton-Schulz step in matrix form: X (3 I - X^T X) / 2 with X = [o a] (3 x 2).
    X = np.stack([T[:, 0:3], T[:, 3:6]], axis=2)
    G = np.einsum("nki,nkj->nij", X, X)
    Y = X @ (1.5 * np.eye(2) - 0.5 * G)
    return np.hstack([Y[:, :, 0], Y[:, :, 1], T[:, 6:9]])


@operation(section="4.2.4, Eq. (33) to first order", reference=_quat_reference,
           unit=(), search=False)
def quat_normalize_first_order(q: Quat4) -> Quat4:
    """``q (3 - |q|^2) / 2``: one Newton step toward ``q / |q|``, no square root."""
    (h,) = let([(3 - q.s * q.s - dot(q.v, q.v)) / 2])
    return Quat(q.s * h, q.v * h)


@operation(section="4.2.4, first order", reference=_ht_reference,
           unit=(), search=False)
def ht_normalize_first_order(T: HT) -> HT:
    """One Newton-Schulz step toward the orthonormal pair nearest to (o, a):
    ``o (3 - o.o) / 2 - (o.a / 2) a`` and ``a (3 - a.a) / 2 - (o.a / 2) o``, no square
    root. The o-a plane is kept; the translation is passed through."""
    ho, ha, he = let([(3 - dot(T.o, T.o)) / 2, (3 - dot(T.a, T.a)) / 2, dot(T.o, T.a) / 2])
    return HTView(T.o * ho - T.a * he, T.a * ha - T.o * he, T.p)


CORRECTIONS: dict[str, Operation] = {op.name: op for op in collect(dict(globals()))}
