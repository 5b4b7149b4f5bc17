#!/usr/bin/env python3
"""Do streaming (non-temporal) stores pay out of cache? Issue 12 asks the batch C to
sit within 1.1x of the ordinary-store floor at N = 1e6, "and below it where streaming
stores pay". This times, for the bytes each kernel reads and writes, a copy with
ordinary stores (the bench's "store floor"), the same copy with AVX streaming stores
(:meth:`~spatialgen.bench.harness.Harness.floor_timer`), and the kernel's ``_batch``,
interleaved round by round as ``spatialgen bench`` does; it prints the medians and
the medians of the rounds' ratios. A streaming floor below the ordinary one is what a
kernel with streaming stores could gain.

    python scripts/bench_streaming.py [--n 1000000] [--rounds 15] [--c-dir DIR/c]

Needs AVX (the streaming copy is AVX code).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from spatialgen import cbatch
from spatialgen.bench.harness import Harness
from spatialgen.bench.measure import Row
from spatialgen.bench.measure import _sample as sample  # the bench's interleaved rounds
from spatialgen.pipeline import default_operations
from spatialgen.samples import sample_inputs

KERNELS = ("ht_apply", "qv_apply", "ht_compose", "qv_compose", "ht_inverse", "qv_inverse")
SAMPLE_SECONDS = 0.05


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=1_000_000)
    parser.add_argument("--rounds", type=int, default=15)
    parser.add_argument("--c-dir", type=Path, default=None)
    args = parser.parse_args(argv)
    harness = Harness(source_dir=args.c_dir, eigen=False)
    ops = default_operations()
    print("| kernel | N | bytes/element | store floor ns | streaming floor ns "
          "| streaming / store | C _batch / store floor |")  # fmt: skip
    print("|---|---|---|---|---|---|---|")
    for name in KERNELS:
        op = ops[name]
        inputs = sample_inputs(op, args.n)
        ins = [inputs[p.name] for p in op.inputs]
        outs = [np.empty((args.n, p.layout.size)) for p in op.outputs]
        nread, nwrite = sum(a.nbytes for a in ins), sum(a.nbytes for a in outs)
        timers = {
            "C": harness.batch_timer(f"{cbatch.PACKAGE}_{name}_batch", [*ins, *outs], len(ins)),
            "store": harness.floor_timer(nread, nwrite, stores=True),
            "streaming": harness.floor_timer(nread, nwrite, streaming=True),
        }
        row = Row(name, args.n, (nread + nwrite) // args.n,
                  sample(timers, args.n, args.rounds, SAMPLE_SECONDS), {})  # fmt: skip
        med = {k: f.median for k, f in row.figures.items()}
        print(f"| {name} | {args.n:,} | {row.bytes_per_element} | {med['store']:.2f} "
              f"| {med['streaming']:.2f} | {row.ratio('streaming', 'store'):.2f} "
              f"| {row.ratio('C', 'store'):.2f} |")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
