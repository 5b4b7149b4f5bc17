"""Tree-height reduction: reshape sums and products so that they finish as early as
their operands allow, at the same operation counts.

    Kernel --reassociate(profile)--> Kernel     (same counts, critical path <= before)

    ((a + b) - c) + d      leaves +a +b -c +d, all ready in cycle 0, depth 3
    (a + b) + (d - c)      the two ready first are combined first, depth 2

A *chain* is a tree of ADD/SUB (or of MUL) instructions whose inner results are
read exactly once, by the tree itself, and are no output. Its leaves, each with
the sign it carries through the subtractions, are combined two at a time, always
the two that are ready first (Huffman's rule for ``max(r_a, r_b) + L``, which
minimizes the finishing time of the chain); signs stay exact: ``+a, -b`` gives
``a - b``, ``-a, -b`` gives ``a + b`` carried as negative, and a chain always
has a positive leaf (the leftmost), so its root comes out positive without a
negation. A chain of n leaves is rebuilt with n - 1 instructions of its own
class, so the paper's counts are unchanged (the ``fma`` convention of
:mod:`spatialgen.cost` may pair multiplies with different adds).
"""

from __future__ import annotations

import heapq

from spatialgen.ir import Instr, Kernel, Op, Operand, Temp, verify
from spatialgen.machine import PAPER_MACHINE, LatencyProfile

_FAMILY = {Op.ADD: "add", Op.SUB: "add", Op.MUL: "mul"}


def _inner_nodes(kernel: Kernel) -> set[Temp]:
    """The chain instructions read once, by an instruction of their own family, and
    by no output."""
    readers: dict[Temp, list[Op]] = {}
    for ins in kernel.body:
        for t in ins.temps():
            readers.setdefault(t, []).append(ins.op)
    outputs = {a for _, _, a in kernel.results if isinstance(a, Temp)}
    family = {ins.dest: _FAMILY.get(ins.op) for ins in kernel.body}
    inner = set()
    for t, ops in readers.items():
        if t not in outputs and family[t] and len(ops) == 1 and _FAMILY.get(ops[0]) == family[t]:
            inner.add(t)
    return inner


class _Rebuilder:
    def __init__(self, kernel: Kernel, profile: LatencyProfile) -> None:
        self.profile = profile
        self.defs = {ins.dest: ins for ins in kernel.body}
        self.inner = _inner_nodes(kernel)
        self.new: dict[Temp, Operand] = {}
        self.ready: dict[Temp, int] = {}  # new temporary -> cycle its value is ready
        self.body: list[Instr] = []

    def ready_of(self, a: Operand) -> int:
        return self.ready[a] if isinstance(a, Temp) else 0

    def emit(self, op: Op, args: tuple[Operand, ...]) -> Temp:
        dest = Temp(len(self.body))
        self.body.append(Instr(dest, op, args))
        start = max((self.ready_of(a) for a in args), default=0)
        self.ready[dest] = start if op is Op.SCALE else start + self.profile.of(op)
        return dest

    def arg(self, a: Operand) -> Operand:
        return self.new[a] if isinstance(a, Temp) else a

    def leaves(self, a: Operand, sign: int, out: list[tuple[int, Operand]]) -> None:
        """The leaves under ``a``, in program order, with their signs."""
        if isinstance(a, Temp) and a in self.inner:
            ins = self.defs[a]
            self.leaves(ins.args[0], sign, out)
            self.leaves(ins.args[1], -sign if ins.op is Op.SUB else sign, out)
        else:
            out.append((sign, self.arg(a)))

    def chain(self, ins: Instr) -> Operand:
        terms: list[tuple[int, Operand]] = []
        self.leaves(ins.args[0], 1, terms)
        self.leaves(ins.args[1], -1 if ins.op is Op.SUB else 1, terms)
        heap = [(self.ready_of(a), k, s, a) for k, (s, a) in enumerate(terms)]
        heapq.heapify(heap)
        order = len(heap)
        while len(heap) > 1:
            _, _, s1, a = heapq.heappop(heap)
            _, _, s2, b = heapq.heappop(heap)
            if ins.op is Op.MUL:
                value, sign = self.emit(Op.MUL, (a, b)), 1
            elif s1 == s2:
                value, sign = self.emit(Op.ADD, (a, b)), s1
            elif s1 > 0:
                value, sign = self.emit(Op.SUB, (a, b)), 1
            else:
                value, sign = self.emit(Op.SUB, (b, a)), 1
            heapq.heappush(heap, (self.ready[value], order, sign, value))
            order += 1
        _, _, sign, root = heap[0]
        assert sign > 0, "a chain's leftmost leaf is positive"
        return root

    def run(self, kernel: Kernel) -> Kernel:
        for ins in kernel.body:
            if ins.dest in self.inner:
                continue
            if ins.op in _FAMILY:
                self.new[ins.dest] = self.chain(ins)
            else:
                self.new[ins.dest] = self.emit(ins.op, tuple(self.arg(a) for a in ins.args))
        results = tuple((port, i, self.arg(a)) for port, i, a in kernel.results)
        return kernel.with_body(tuple(self.body), results)


def reassociate(kernel: Kernel, profile: LatencyProfile = PAPER_MACHINE) -> Kernel:
    """Rebuild every ADD/SUB and MUL chain of ``kernel`` by ready times under ``profile``.

    The critical path under ``profile`` never grows: every chain finishes no later
    than before, given leaves ready no later than before. Repeated instructions
    are kept (no value numbering), so the counts stay exactly as they were.

    Args:
        kernel: a kernel that passes :func:`spatialgen.ir.verify`.
        profile: the latencies that define "ready first".
    """
    out = _Rebuilder(kernel, profile).run(kernel)
    verify(out)
    return out
