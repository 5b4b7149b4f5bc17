"""Emitters: one renderer per target behind one interface (:class:`Target`)."""

from spatialgen.emit.base import CostedKernel, EmitContext, Target
from spatialgen.emit.c import CTarget
from spatialgen.emit.python import PythonTarget

TARGETS: dict[str, Target] = {
    "python": PythonTarget(numba=False),
    "numba": PythonTarget(numba=True),
    "c": CTarget(),
}

__all__ = ["TARGETS", "CostedKernel", "EmitContext", "Target"]
