"""What the emitters take and give.

Unit(name, costed, float32, schedules)  one operation, ready to print
Emission(files, entries)                what a target wrote: path -> text, and
                                        every function those files define
"""

from __future__ import annotations

from dataclasses import dataclass, field

from spatialgen.cost import CostedKernel
from spatialgen.emit.base import Emitted
from spatialgen.ir import Kernel
from spatialgen.schedule import Schedule


@dataclass(frozen=True)
class Unit:
    """One operation: its float64 kernel with counts, the kernel its float32 forms
    print (lowered for float32, so that thresholds follow the precision), and the
    schedules to emit as scheduled forms."""

    costed: CostedKernel
    float32: Kernel
    schedules: tuple[Schedule, ...] = ()

    def __post_init__(self) -> None:
        procs = [s.P for s in self.schedules]
        twice = sorted({p for p in procs if procs.count(p) > 1})
        if twice:
            names = ", ".join(f"{self.name}_p{p}" for p in twice)
            raise ValueError(f"scheduled twice on the same processors: {names}")

    @property
    def name(self) -> str:
        return self.costed.kernel.name


@dataclass
class Emission:
    """Files (path relative to the output folder -> text) and what they define."""

    files: dict[str, str] = field(default_factory=dict)
    entries: list[Emitted] = field(default_factory=list)

    def add(self, other: Emission) -> None:
        # both Python targets write the package __init__, the same text: either alone
        # gives an importable package
        clash = sorted(p for p in set(self.files) & set(other.files)
                       if self.files[p] != other.files[p])  # fmt: skip
        if clash:
            raise AssertionError(f"two emitters write {', '.join(clash)}")
        self.files.update(other.files)
        self.entries.extend(other.entries)
