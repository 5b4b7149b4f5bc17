"""The shared layouts: how the values of each kind of argument lie in a flat block,
the same in every target (no sympy here: the IR and the emitters read these).

    Layout(name, size, fields, kind, signs, unit)      Port(name, layout)

``kind`` names the symbolic view an operation's body gets of such an input
(:data:`spatialgen.spec.VIEWS`). ``unit`` is the default assumption of an
operation about such an input: the rigid transforms (HT, QV) are assumed to be
rigid, a unit quaternion and an orthonormal frame; an operation says otherwise
with ``@operation(unit=...)`` (a normalizer takes transforms that are not).
"""

from __future__ import annotations

from dataclasses import dataclass

from spatialgen.errors import UserError


@dataclass(frozen=True)
class Layout:
    """A flat block of float64 values with a documented element order."""

    name: str
    size: int
    fields: str
    kind: str = "column"  # ht, qv, quat, mat34, scalar or column
    signs: bool = False  # every element is +1 or -1 (the Python forms refuse other values)
    unit: bool = False  # assumed rigid (unit quaternion, orthonormal frame) unless said otherwise

    def __repr__(self) -> str:
        return self.name


HT = Layout("HT", 9, "[ox, oy, oz, ax, ay, az, px, py, pz]", "ht", unit=True)
QV = Layout("QV", 7, "[s, x, y, z, px, py, pz]", "qv", unit=True)
Quat4 = Layout("Quat", 4, "[s, x, y, z]", "quat")
Vec3 = Layout("Vec3", 3, "[x, y, z]")
Mat34 = Layout("Mat34", 12, "[R00, R01, R02, px, R10, R11, R12, py, R20, R21, R22, pz]", "mat34")
Scalar = Layout("Scalar", 1, "[value]", "scalar")


def Vec(n: int) -> Layout:  # noqa: N802 - reads as a type in annotations
    """A generic column of ``n`` values."""
    if n < 1:
        raise UserError(f"Vec({n}): a vector needs at least one element")
    return Layout(f"Vec{n}", n, f"[v0 .. v{n - 1}]")


def Signs(n: int) -> Layout:  # noqa: N802 - reads as a type in annotations
    """``n`` choices, each exactly +1.0 or -1.0 (a configuration): the Python forms
    raise ValueError for any other value, a boolean included."""
    if n < 1:
        raise UserError(f"Signs({n}): a choice needs at least one element")
    return Layout(f"Signs{n}", n, f"[c0 .. c{n - 1}], each +1 or -1", signs=True)


@dataclass(frozen=True)
class Port:
    """A named argument of a kernel."""

    name: str
    layout: Layout
