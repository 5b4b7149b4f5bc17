"""The machine a schedule runs on: latency profiles and the one table of operation classes.

    Op --OP_CLASS--> class (one of CLASSES) --LatencyProfile.of()--> cycles
    PROFILES {"paper": PAPER_MACHINE, "modern": MODERN}, or load_profile(file.toml)

Every latency is a whole number of cycles from 1 to :data:`MAX_LATENCY`; a
profile that breaks the rule is refused when it is built, so that the scheduler
never sees one. A bad profile file is a :class:`ProfileError`.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from spatialgen.errors import UserError
from spatialgen.ir import Op

CLASSES = ("add", "mul", "div", "sqrt", "trig", "cmp")
OP_CLASS: dict[Op, str] = {
    Op.ADD: "add", Op.SUB: "add", Op.MUL: "mul", Op.DIV: "div", Op.SQRT: "sqrt",
    Op.SIN: "trig", Op.COS: "trig", Op.ATAN2: "trig", Op.GT: "cmp", Op.GE: "cmp",
    Op.AND: "cmp", Op.SELECT: "cmp", Op.MAX: "cmp", Op.MIN: "cmp", Op.ABS: "cmp",
    Op.COPYSIGN: "cmp", Op.FMA: "mul",  # a fused multiply-add issues and finishes as a mul
}  # fmt: skip

MAX_LATENCY = 10_000
"""The longest latency a profile may give, in cycles: far above any real operation
(a libm call takes about a hundred cycles, a miss to memory a few hundred), and
low enough that a schedule's length stays a printable number of cycles."""

_RULE = f"must be a whole number of cycles from 1 to {MAX_LATENCY}"


class ProfileError(UserError, ValueError):
    """A latency profile that breaks the rules of :func:`load_profile`.

    It is also a ``ValueError``, the error the profile readers raised before.
    """


def _problem(table: Mapping[str, object]) -> str | None:
    """What is wrong with a table of latencies by class, in words, or None."""
    unknown = sorted(set(table) - set(CLASSES))
    if unknown:
        return f"unknown operation class {', '.join(unknown)}; the classes are {', '.join(CLASSES)}"
    missing = [c for c in CLASSES if c not in table]
    if missing:
        return f"no latency for {', '.join(missing)}; set every class: {', '.join(CLASSES)}"
    for c in CLASSES:
        v = table[c]
        # bool is an int to Python, and a float (even 3.0 or nan) is no whole cycle count
        if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= MAX_LATENCY:
            shown = "nan" if isinstance(v, float) and math.isnan(v) else repr(v)
            return f"latency of {c} {_RULE}, not {shown}"
    return None


@dataclass(frozen=True)
class LatencyProfile:
    """Cycles from issue to result for each class of operation (see :data:`CLASSES`).

    Raises:
        ProfileError: a class is unknown or missing, or a latency is not a whole
            number of cycles from 1 to :data:`MAX_LATENCY`.
    """

    name: str
    latency: Mapping[str, int]

    def __post_init__(self) -> None:
        problem = _problem(self.latency)
        if problem is not None:
            raise ProfileError(f"latency profile {self.name!r}: {problem}")

    def of(self, op: Op) -> int:
        """The latency of one (non-free) operation.

        Args:
            op: any operation but ``SCALE``.
        """
        return self.latency[OP_CLASS[op]]


PAPER_MACHINE = LatencyProfile("paper", dict.fromkeys(CLASSES, 1))
"""Sec. 4.3: one cycle per add or multiply; the paper also takes a square root,
a division (counted as a multiply) and a trigonometric call as one cycle."""

MODERN = LatencyProfile("modern", {"add": 4, "mul": 4, "div": 13, "sqrt": 15, "trig": 40, "cmp": 4})
"""Typical x86-64 scalar double latencies (Intel Skylake, as listed in Agner Fog's
instruction tables): ADDSD/SUBSD and MULSD 4, DIVSD 13-14, SQRTSD 15-16,
CMPSD/MAXSD/MINSD 4 (the class takes its slowest member; ANDPD or BLENDVPD are
1-2). There is no SSE sine or arctangent: 40 cycles is an estimate for a libm
call, the low end of what such calls take."""

PROFILES: dict[str, LatencyProfile] = {p.name: p for p in (PAPER_MACHINE, MODERN)}


def load_profile(path: str | Path) -> LatencyProfile:
    """Read a latency profile from a TOML file.

    The file sets every class once, each to a whole number of cycles from 1 to
    :data:`MAX_LATENCY` (10000), and may name the profile (default: the file's stem)::

        name = "my-dsp"
        [latency]
        add = 3
        mul = 3
        div = 12
        sqrt = 12
        trig = 30
        cmp = 1

    Args:
        path: the TOML file.

    Raises:
        ProfileError: the file cannot be read or is not TOML, a key or class is
            unknown, a class is missing, or a latency breaks the rule above (zero,
            negative, fractional, a boolean, NaN, or above the maximum).
    """
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as e:
        raise ProfileError(f"{path}: not a TOML file: {e}") from e
    except (OSError, UnicodeDecodeError) as e:
        raise ProfileError(f"{path}: cannot read the profile: {e}") from e
    table = data.get("latency")
    if not isinstance(table, dict):
        raise ProfileError(f"{path}: needs a [latency] table setting {', '.join(CLASSES)}")
    extra = sorted(set(data) - {"name", "latency"})
    if extra:
        raise ProfileError(f"{path}: unknown key {', '.join(extra)}; a profile has name, latency")
    name = data.get("name", path.stem)
    if not isinstance(name, str) or not name:
        raise ProfileError(f"{path}: 'name' must be a non-empty string")
    problem = _problem(table)
    if problem is not None:
        raise ProfileError(f"{path}: {problem}")
    return LatencyProfile(name, {c: table[c] for c in CLASSES})
