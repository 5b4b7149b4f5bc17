"""The cost of the Puma 560's inverse kinematics per component of the paper's
table (Sec. 5), compiled and counted as the build compiles every kernel.

    ik_component_counts(count, offsets) -> [(row label, Counts)..., ("total", Counts)]
"""

from __future__ import annotations

from collections.abc import Callable

from spatialgen.cost import Counts
from spatialgen.puma import (
    CHARGE_ORDER,
    DEFAULT,
    IK_ROWS,
    PumaOffsets,
    prefix_operation,
    puma_operations,
)
from spatialgen.spec import Operation


def ik_component_counts(
    count: Callable[[Operation], Counts], offsets: PumaOffsets = DEFAULT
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
        offsets: the offsets a1..a5 of Eq. (35).

    Returns:
        (row label, counts) in the paper's row order, then ("total", counts of
        the ``puma_ik`` kernel itself), which equals the sum of the rows.
    """
    charged: dict[str, Counts] = {}
    before = Counts()
    for k in range(1, len(CHARGE_ORDER) + 1):
        now = count(prefix_operation(CHARGE_ORDER[:k], offsets))
        diff = {key: v - before.as_dict()[key] for key, v in now.as_dict().items()}
        if min(diff.values()) < 0:
            raise AssertionError(f"{CHARGE_ORDER[k - 1]}: adding it lowered a count: {diff}")
        charged[CHARGE_ORDER[k - 1]] = Counts(**diff)
        before = now
    ik = next(op for op in puma_operations(offsets) if op.name == "puma_ik")
    total = count(ik)
    if total != before:
        raise AssertionError(f"puma_ik costs {total.summary()}, its components {before.summary()}")
    return [(label, charged[name]) for label, name in IK_ROWS] + [("total", total)]
