"""The cost of the Puma 560's inverse kinematics per component of the paper's
table (Sec. 5), compiled and counted as the build compiles every kernel.

    ik_component_counts(count, geometry) -> [(row label, Counts)..., ("total", Counts)]
    arm_ik(geometry, compile, schedule) -> ArmIK (those rows and the IK's schedules)
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

from spatialgen.cost import CostedKernel, Counts
from spatialgen.geometry import Geometry
from spatialgen.ir import Kernel
from spatialgen.puma import CHARGE_ORDER, DEFAULT, IK_ROWS, prefix_operation, puma_operations
from spatialgen.schedule import Schedule
from spatialgen.spec import Operation

ARM_PROCESSORS = (1, 2, 4, 8)
"""The processor counts the report schedules each geometry's ``puma_ik`` on (the
paper schedules no IK)."""


@dataclass(frozen=True)
class ArmIK:
    """One geometry's ``puma_ik``: its cost per component, then its schedules."""

    geometry: Geometry
    rows: Sequence[tuple[str, Counts]]
    schedules: Sequence[Schedule]


def ik_component_counts(
    count: Callable[[Operation], Counts], geometry: Geometry = DEFAULT
) -> list[tuple[str, Counts]]:
    """The cost of ``puma_ik`` per component of the paper's table, from the IR.

    Component k is charged the instructions that computing it adds to the
    components charged before it (order: theta1, theta2, theta3, wrist
    quaternion, theta5, theta4, theta6, flags): the optimized kernel of the
    first k components, counted, less that of the first k - 1. The wrist
    quaternion is no output of ``puma_ik`` and is compiled as one here.

    Args:
        count: the counts of an operation compiled as the build compiles it (the
            declarations do not compile: the caller's compile stage does).
        geometry: the arm (see :mod:`spatialgen.geometry`).

    Returns:
        (row label, counts) in the paper's row order, then ("total", counts of
        the ``puma_ik`` kernel itself), which equals the sum of the rows.
    """
    charged: dict[str, Counts] = {}
    before = Counts()
    for k in range(1, len(CHARGE_ORDER) + 1):
        now = count(prefix_operation(CHARGE_ORDER[:k], geometry))
        diff = {key: v - before.as_dict()[key] for key, v in now.as_dict().items()}
        if min(diff.values()) < 0:
            raise AssertionError(f"{CHARGE_ORDER[k - 1]}: adding it lowered a count: {diff}")
        charged[CHARGE_ORDER[k - 1]] = Counts(**diff)
        before = now
    ik = next(op for op in puma_operations(geometry) if op.name == "puma_ik")
    total = count(ik)
    if total != before:
        raise AssertionError(f"puma_ik costs {total.summary()}, its components {before.summary()}")
    return [(label, charged[name]) for label, name in IK_ROWS] + [("total", total)]


def arm_ik(
    geometry: Geometry,
    compile_op: Callable[[Operation], CostedKernel],
    schedule: Callable[[Kernel, int], Schedule],
) -> ArmIK:
    """``puma_ik`` of ``geometry``, costed per component (under the counts of
    ``compile_op``'s paper convention) and scheduled on :data:`ARM_PROCESSORS`."""
    rows = ik_component_counts(lambda op: compile_op(op).paper, geometry)
    ik = next(op for op in puma_operations(geometry) if op.name == "puma_ik")
    kernel = compile_op(ik).kernel
    return ArmIK(geometry, rows, [schedule(kernel, p) for p in ARM_PROCESSORS])
