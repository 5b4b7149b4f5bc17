"""Emitters: one renderer per target behind one interface, each printing every
form of every kernel (scalar, float32, batched, gufunc, scheduled) from the
target-neutral :class:`~spatialgen.emit.body.Body`. The C target's files come
with the FMA form's (:mod:`spatialgen.emit.fma`).

    emit(units, ctx, targets) -> Emission(files, entries)
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

from spatialgen.emit.base import EmitContext, Emitted
from spatialgen.emit.c import CTarget
from spatialgen.emit.fma import FmaTarget
from spatialgen.emit.listings import render_listings
from spatialgen.emit.python import PythonTarget
from spatialgen.emit.unit import Emission, Unit


class Target(Protocol):
    @property
    def name(self) -> str: ...

    def render(self, units: Sequence[Unit], ctx: EmitContext) -> Emission:
        """The target's files, and every function they define."""
        ...


TARGETS: dict[str, Target] = {
    "python": PythonTarget(numba=False),
    "numba": PythonTarget(numba=True),
    "c": CTarget(),
}
# What a target's files come with: the C kernels with their FMA form.
COMPANIONS: dict[str, tuple[Target, ...]] = {"c": (FmaTarget(),)}


def emit(units: Sequence[Unit], ctx: EmitContext, targets: Sequence[str]) -> Emission:
    """Every file of ``targets`` and the schedule listings, in one Emission.

    Args:
        units: the compiled operations with their schedules.
        ctx: the package name and the build's convention.
        targets: names from :data:`TARGETS`.
    """
    out = Emission()
    for name in targets:
        for target in (TARGETS[name], *COMPANIONS.get(name, ())):
            out.add(target.render(units, ctx))
    out.add(render_listings(units))
    return out


__all__ = ["TARGETS", "EmitContext", "Emission", "Emitted", "Target", "Unit", "emit"]
