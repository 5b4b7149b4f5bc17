"""Symbolic vectors and quaternions over sympy, in the paper's forms.

Everything here builds *unexpanded* sympy trees: ``cross(o, a)`` is kept as
``o_y a_z - o_z a_y`` and never multiplied out into its consumers, so that the
operation counts of the lowered program are those of the formula as written
(Funda & Paul count the formulas, not their expansions).

    Vec3  = sympy 3x1 Matrix
    Quat  = (s, v) with s a scalar expression and v a Vec3, scalar first
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import TypeAlias

import sympy as sp

Vec3: TypeAlias = sp.Matrix

# The let-bindings of the operation being traced (a stack: traces do not nest in
# practice, but a stack keeps an inner trace from writing into an outer one).
_FRAMES: list[list[tuple[sp.Symbol, sp.Expr]]] = []


@contextmanager
def bindings() -> Iterator[list[tuple[sp.Symbol, sp.Expr]]]:
    """Collect the values that :func:`let` materializes while a body is traced."""
    frame: list[tuple[sp.Symbol, sp.Expr]] = []
    _FRAMES.append(frame)
    try:
        yield frame
    finally:
        _FRAMES.pop()


def let(elems: Sequence[sp.Expr]) -> list[sp.Expr]:
    """Materialize values: each becomes a symbol bound to its expression, computed
    once, as the paper computes a normalized operator before using it. Without
    this, sympy would fold ``o/|o|`` into every product that uses it and the
    program would no longer be the paper's (nor, in general, cheaper)."""
    if not _FRAMES:
        return list(elems)
    frame = _FRAMES[-1]
    out: list[sp.Expr] = []
    for e in elems:
        e = sp.sympify(e)
        if e.is_Atom:
            out.append(e)
        else:
            sym = sp.Symbol(f"_let{len(frame)}", real=True)
            frame.append((sym, e))
            out.append(sym)
    return out


def vec3(elems: Sequence[sp.Expr]) -> Vec3:
    """A 3x1 column from three scalar expressions."""
    if len(elems) != 3:
        raise ValueError(f"a 3-vector needs 3 elements, got {len(elems)}")
    return sp.Matrix(3, 1, list(elems))


def dot(u: Vec3, v: Vec3) -> sp.Expr:
    """u . v: 3 mul, 2 add."""
    return u[0] * v[0] + u[1] * v[1] + u[2] * v[2]


def cross(u: Vec3, v: Vec3) -> Vec3:
    """u x v: 6 mul, 3 add."""
    return vec3(
        [
            u[1] * v[2] - u[2] * v[1],
            u[2] * v[0] - u[0] * v[2],
            u[0] * v[1] - u[1] * v[0],
        ]
    )


def norm_squared(elems: Sequence[sp.Expr]) -> sp.Expr:
    """Sum of squares of the elements: n mul, n - 1 add."""
    return sp.Add(*[e**2 for e in elems])


def normalized(elems: Sequence[sp.Expr]) -> list[sp.Expr]:
    """Elements divided by their Euclidean norm, materialized (:func:`let`):
    2n mul (a division counts as one), n - 1 add, 1 sqrt under the paper's
    convention."""
    r = sp.sqrt(norm_squared(elems))
    return let([e / r for e in elems])


def normalized_scaled(
    elems: Sequence[sp.Expr], nan_with: sp.Expr | None = None, floor: sp.Expr | None = None
) -> list[sp.Expr]:
    """Elements divided by their Euclidean norm, correct over the whole range of
    the precision: the elements are first divided by the largest |element| m, so
    that no square overflows or underflows; materialized (:func:`let`). n abs and
    n - 1 max (counted as cmp), 2n mul (divisions), n mul, n - 1 add, 1 sqrt under
    the paper's convention. A zero, infinite or NaN input gives NaN in every result
    (0/m or inf/inf is NaN); so does a NaN ``nan_with`` (a component of a unit
    vector, which is >= -1 unless NaN), and a largest |element| not above ``floor``
    (rounding noise, no direction), each at 2 cmp more: a comparison and a selection
    (m = 0 makes every quotient inf or NaN, and then every result NaN)."""
    # unevaluated: sympy would compare every pair of arguments to simplify (seconds)
    (m,) = let([sp.Max(*[sp.Abs(e) for e in elems], evaluate=False)])
    if floor is not None:
        (m,) = let([sp.Piecewise((m, m > floor), (0, True))])
    ys = let([e / m for e in elems])
    (r,) = let([sp.sqrt(norm_squared(ys))])
    if nan_with is not None:
        (r,) = let([sp.Piecewise((r, nan_with >= -2), (nan_with, True))])
    return let([y / r for y in ys])


@dataclass(frozen=True)
class Quat:
    """A quaternion ``[s, <x, y, z>]`` = ``[s, v]`` (paper Eq. 4)."""

    s: sp.Expr
    v: Vec3

    @staticmethod
    def from_elems(elems: Sequence[sp.Expr]) -> Quat:
        if len(elems) != 4:
            raise ValueError(f"a quaternion needs 4 elements, got {len(elems)}")
        return Quat(elems[0], vec3(elems[1:]))

    def elems(self) -> list[sp.Expr]:
        return [self.s, self.v[0], self.v[1], self.v[2]]

    def conj(self) -> Quat:
        """Conjugate ``[s, -v]`` (Eq. 7); the inverse of a unit quaternion. Free."""
        return Quat(self.s, -self.v)

    def __mul__(self, other: Quat) -> Quat:
        """Hamilton product, Eq. (6): ``[s s' - v.v', s v' + s' v + v x v']``.
        16 mul, 12 add. Materialized (:func:`let`) while an operation is traced."""
        s = self.s * other.s - dot(self.v, other.v)
        v = self.s * other.v + other.s * self.v + cross(self.v, other.v)
        # materialized while traced: a chain of products stays linear in size
        # (each product refers to its operands' symbols, not their trees)
        return Quat.from_elems(let([s, *v]))

    def rotate(self, p: Vec3) -> Vec3:
        """``q * p * q^-1`` for a unit quaternion, Eq. (20):
        ``p + 2 s (u x p) + 2 u x (u x p)``. 15 mul, 12 add (doubling free)."""
        t = cross(self.v, p)
        return p + 2 * self.s * t + 2 * cross(self.v, t)

    def normalized(self) -> Quat:
        """``q / |q|``, Eq. (33): 8 mul (4 of them divisions), 3 add, 1 sqrt."""
        return Quat.from_elems(normalized(self.elems()))

    def normalized_scaled(self) -> Quat:
        """``q / |q|`` over the whole range (:func:`normalized_scaled`): 4 abs, 3 max,
        12 mul (8 of them divisions), 3 add, 1 sqrt."""
        return Quat.from_elems(normalized_scaled(self.elems()))
