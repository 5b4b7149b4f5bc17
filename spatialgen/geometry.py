"""The geometry of a Puma-type arm, a build input: the lengths of the chain of
Eq. (35) with a forearm offset ``b``, and how the user's joint angles map to the
chain's::

    T(z,a1) R(z,t1) T(y,a2) R(y,t2) T(z,a3) R(y,t3) T(x,b) T(z,a4) T(z,a5) R(z,t4) R(y,t5) R(z,t6)
    theta_i = zero_i + direction_i q_i   (theta of the chain, q the user's)

A geometry is a TOML file (``spatialgen/data/geometry_<name>.toml`` are the presets)::

    description = "one line, printed in the kernels' docstrings"
    [lengths]            # metres: a1 .. a5, b
    a1 = 0.6718
    ...
    [joints]
    zero = [0, 90, -90, 0, 0, 0]      # degrees
    direction = [1, -1, -1, 1, -1, 1]

Presets: ``paper`` (Eq. 35, the paper's kernels) and ``puma560`` (the arm as
built, the joint angles of Corke's Robotics Toolbox ``Puma560``).

    load_geometry(name or path) -> Geometry;  PRESETS: the preset names
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, fields
from importlib import resources
from pathlib import Path

import sympy as sp

from spatialgen.errors import UserError

PRESETS = ("paper", "puma560")
_LENGTHS = ("a1", "a2", "a3", "a4", "a5", "b")


@dataclass(frozen=True)
class Geometry:
    """A Puma-type arm: the chain of Eq. (35) with a forearm offset.

    Args:
        name: the preset's name or the file's stem.
        description: one line on where the numbers come from.
        a1: height of the shoulder above the base (along z, before joint 1).
        a2: shoulder offset (along y, between joints 1 and 2; any offset along the
            common axis of joints 2 and 3 adds to it).
        a3: upper arm, joint 2 to joint 3 (along z).
        a4: forearm, joint 3 to the wrist centre (along z).
        a5: a further offset along the forearm; only a4 + a5 matters.
        b: forearm offset, along x after joint 3 (Eq. 35 has none).
        zero: the chain's angle t_i, in degrees, where the user's joint i reads 0.
        direction: +1 or -1, the sense of the user's joint i against t_i.
    """

    name: str
    description: str
    a1: float
    a2: float
    a3: float
    a4: float
    a5: float = 0.0
    b: float = 0.0
    zero: tuple[float, ...] = (0.0,) * 6
    direction: tuple[int, ...] = (1,) * 6

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name in _LENGTHS and not math.isfinite(value):
                raise ValueError(f"{f.name} must be a finite number of metres, not {value}")
        if self.a3 <= 0 or self.a4 + self.a5 <= 0:
            raise ValueError("the upper arm a3 and the forearm a4 + a5 must be > 0")
        if len(self.zero) != 6 or not all(math.isfinite(z) for z in self.zero):
            raise ValueError(f"joints.zero must be 6 finite angles in degrees, not {self.zero}")
        if len(self.direction) != 6 or any(d not in (1, -1) for d in self.direction):
            raise ValueError(f"joints.direction must be 6 of +1 or -1, not {self.direction}")

    @property
    def identity_joints(self) -> bool:
        """Whether the user's joint angles are the chain's."""
        return all(z == 0 for z in self.zero) and all(d == 1 for d in self.direction)

    def zero_rad(self, i: int) -> sp.Expr:
        """zero_i in radians, exact for a decimal number of degrees (so that
        cos(90 deg - q) stays sin q)."""
        return sp.pi * sp.Rational(repr(float(self.zero[i]))) / 180

    def summary(self) -> str:
        """The geometry in one line, for docstrings."""
        lengths = ", ".join(f"{n}={getattr(self, n):g}" for n in _LENGTHS)
        pairs = enumerate(zip(self.zero, self.direction, strict=True))
        joints = ", ".join(f"{z:g}{'+' if d > 0 else '-'}q{i + 1}" for i, (z, d) in pairs)
        return f"geometry {self.name!r} ({self.description}): {lengths} m; t = ({joints}) deg"


def _from_toml(name: str, text: str) -> Geometry:
    data = tomllib.loads(text)
    lengths, joints = data.pop("lengths", {}), data.pop("joints", {})
    description = data.pop("description", "")
    extra = [*data, *(k for k in lengths if k not in _LENGTHS),
             *(k for k in joints if k not in ("zero", "direction"))]  # fmt: skip
    if extra:
        raise ValueError(f"unknown key {', '.join(map(str, extra))}")
    if not all(isinstance(v, int | float) for v in [*lengths.values(), *joints.get("zero", [])]):
        raise ValueError("lengths and joints.zero must be numbers")
    zero = tuple(float(z) for z in joints.get("zero", (0,) * 6))
    direction = tuple(joints.get("direction", (1,) * 6))
    return Geometry(name, str(description), **{k: float(v) for k, v in lengths.items()},
                    zero=zero, direction=direction)  # fmt: skip


def load_geometry(name_or_path: str | Path) -> Geometry:
    """A preset by name, or a geometry file.

    Raises:
        UserError: no such preset or file, or the file is not a valid geometry.
    """
    name = str(name_or_path)
    try:
        if name in PRESETS:
            text = resources.files("spatialgen.data").joinpath(f"geometry_{name}.toml")
            return _from_toml(name, text.read_text("utf-8"))
        path = Path(name)
        if not path.is_file():
            raise UserError(f"unknown geometry {name!r}: name a preset ({', '.join(PRESETS)}) "
                            "or a TOML file (see spatialgen.geometry)")  # fmt: skip
        return _from_toml(path.stem, path.read_text("utf-8"))
    except (tomllib.TOMLDecodeError, ValueError, TypeError) as e:
        raise UserError(f"geometry {name}: {e}".replace("\n", " ")) from None


PAPER = load_geometry("paper")
