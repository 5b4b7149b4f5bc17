"""Build time of a naturally written chain of k QV compositions (issue 11, item 2):
trace, compile as written, and the rewrite stage, for k = 1 .. 32.

    python scripts/bench_chains.py [--k 1,2,4,8,16,32]

Prints one row per k: seconds for each step and the counts before and after the
stage (k x (40 mul, 32 add) as written, k x (31, 27) after).
"""

from __future__ import annotations

import argparse
import functools
import time

from spatialgen.cost import PAPER
from spatialgen.layouts import QV, Port
from spatialgen.naive import NAIVE
from spatialgen.rewrite import compile_paper, rewrite, unit
from spatialgen.spec import Operation


def chain(k: int) -> Operation:
    """``A0 A1 ... Ak`` by the naive composition, no ``let`` in the user's body."""
    return Operation(f"qv_chain{k}", tuple(Port(f"A{i}", QV) for i in range(k + 1)),
                     (Port("out", QV),), lambda *xs: functools.reduce(NAIVE["qv_compose"].body, xs),
                     unit=tuple(f"A{i}" for i in range(k + 1)))  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--k", default="1,2,4,8,16,32", help="chain lengths (comma-separated)")
    ks = [int(k) for k in parser.parse_args().k.split(",")]
    print("| k | trace s | compile s | rewrite s | total s | as written | after |")
    print("|---|---|---|---|---|---|---|")
    for k in ks:
        op = chain(k)
        t0 = time.perf_counter()
        op.trace()
        t1 = time.perf_counter()
        before = PAPER.count(compile_paper(op))
        t2 = time.perf_counter()
        done = rewrite(op, unit(op, *op.unit))
        t3 = time.perf_counter()
        print(f"| {k} | {t1 - t0:.2f} | {t2 - t1:.2f} | {t3 - t2:.2f} | {t3 - t0:.2f} | "
              f"{before.mul}/{before.add} | {done.after.mul}/{done.after.add} |")  # fmt: skip


if __name__ == "__main__":
    main()
