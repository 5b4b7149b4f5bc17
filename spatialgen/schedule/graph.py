"""The dependency graph of a kernel's costed instructions, and its free scalings.

Kernel --free_aliases()--> {Temp: (factor, operand)}     (SCALE chains folded)
Kernel --dag(profile)----> Dag(instrs, preds, succs, latency, release, tail)
                             |-- work, critical_path, width, lower_bound(P)
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

from spatialgen.ir import Instr, Kernel, Op, Operand, Temp
from spatialgen.machine import PAPER_MACHINE, LatencyProfile


def free_aliases(kernel: Kernel) -> dict[Temp, tuple[float, Operand]]:
    """Every ``SCALE`` temporary as (factor, the operand it scales), chains folded.

    Args:
        kernel: any kernel.
    """
    alias: dict[Temp, tuple[float, Operand]] = {}
    for ins in kernel.body:
        if ins.op is Op.SCALE:
            x, k = ins.args
            factor, base = alias.get(x, (1.0, x)) if isinstance(x, Temp) else (1.0, x)
            alias[ins.dest] = (factor * float(k), base)  # type: ignore[arg-type]
    return alias


@dataclass(frozen=True)
class Dag:
    """The dependencies between a kernel's non-free instructions, nodes 0..n-1 in
    program order.

    ``release[i]`` is the earliest issue cycle of node i (ASAP, from 1) and
    ``tail[i]`` the cycles from its issue to the end of the longest path through
    it, its own latency included.
    """

    kernel: Kernel
    profile: LatencyProfile
    instrs: tuple[Instr, ...]
    preds: tuple[tuple[int, ...], ...]
    succs: tuple[tuple[int, ...], ...]
    latency: tuple[int, ...]
    release: tuple[int, ...]
    tail: tuple[int, ...]

    @property
    def work(self) -> int:
        """Instructions that take a processor."""
        return len(self.instrs)

    @property
    def critical_path(self) -> int:
        """Cycles with unlimited processors: the longest latency-weighted path."""
        return max((r + q - 1 for r, q in zip(self.release, self.tail, strict=True)), default=0)

    @property
    def width(self) -> int:
        """The most instructions that ASAP issues in one cycle."""
        levels: dict[int, int] = {}
        for r in self.release:
            levels[r] = levels.get(r, 0) + 1
        return max(levels.values(), default=0)

    def lower_bound(self, processors: int) -> int:
        """max(critical path, ceil(work / P) + the smallest latency - 1).

        Args:
            processors: P >= 1.
        """
        if not self.instrs:
            return 0
        work = math.ceil(self.work / processors) + min(self.latency) - 1
        return max(self.critical_path, work)

    def cycles(self, issue: Mapping[int, int]) -> int:
        """The cycle the last result is ready in, for issue cycles by node.

        Args:
            issue: the issue cycle of every node.
        """
        return max((c + self.latency[i] - 1 for i, c in issue.items()), default=0)


def dag(kernel: Kernel, profile: LatencyProfile = PAPER_MACHINE) -> Dag:
    """The dependency graph of ``kernel``'s non-free instructions under ``profile``.

    Args:
        kernel: a kernel that passes :func:`spatialgen.ir.verify`.
        profile: the latencies.
    """
    alias = free_aliases(kernel)
    instrs = tuple(ins for ins in kernel.body if ins.op is not Op.SCALE)
    node = {ins.dest: i for i, ins in enumerate(instrs)}
    preds: list[tuple[int, ...]] = []
    for ins in instrs:
        bases = (alias.get(a, (1.0, a))[1] for a in ins.temps())
        preds.append(tuple(sorted({node[b] for b in bases if isinstance(b, Temp)})))
    succs: list[list[int]] = [[] for _ in instrs]
    for i, before in enumerate(preds):
        for p in before:
            succs[p].append(i)
    latency = tuple(profile.of(ins.op) for ins in instrs)
    release = [1] * len(instrs)
    for i, before in enumerate(preds):
        release[i] = max((release[p] + latency[p] for p in before), default=1)
    tail = [0] * len(instrs)
    for i in reversed(range(len(instrs))):
        tail[i] = latency[i] + max((tail[s] for s in succs[i]), default=0)
    return Dag(
        kernel, profile, instrs, tuple(preds), tuple(tuple(s) for s in succs), latency,
        tuple(release), tuple(tail),
    )  # fmt: skip
