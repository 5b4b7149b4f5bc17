#!/usr/bin/env python3
"""What the argument checks of the scalar Numba kernels cost inside a user's own
``@njit`` loop, where the kernels inline: the generated ``spatialkernels.numba``
against the same module as it was before the checks (checks stripped, the plain
``njit`` decorator), in one run, interleaved.

    python scripts/bench_checks.py [--n 100000] [--repeats 15]

Prints, per kernel, the median time per call of each and the ratio checked /
unchecked (the issue's bound: within 5%).
"""

from __future__ import annotations

import argparse
import importlib
import os
import re
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numba
import numpy as np

REPO = Path(__file__).resolve().parents[1]
PACKAGE = Path(os.environ.get("KERNELS", REPO / "generated" / "python" / "spatialkernels"))
KERNELS = {  # name -> sizes of its inputs, output size
    "qv_apply": ((7, 3), 3),
    "qv_compose": ((7, 7), 7),
    "ht_apply": ((9, 3), 3),
    "ht_compose": ((9, 9), 9),
    "quat_normalize": ((4,), 4),
}


def unchecked_copy() -> Path:
    """The generated package with every argument check removed from numba.py."""
    root = Path(tempfile.mkdtemp(prefix="spatialgen-unchecked-"))
    target = root / "unchecked"
    target.mkdir()
    for path in PACKAGE.glob("*.py"):
        text = path.read_text()
        if path.name == "_jit.py":  # the decorator as it was before the checks
            text = text.replace(', inline="always")', ")")
        if path.name == "numba.py":
            text = re.sub(r"\n    if not \(_vector.*\n        raise ValueError\(.*\)", "", text)
            text = re.sub(r"\n    if not \(_sign.*\n        raise ValueError\(.*\)", "", text)
        (target / path.name).write_text(text)
    return root


def loop(kernel, arity: int):  # noqa: ANN001, ANN201 - a numba dispatcher and its loop
    """A user's loop: the kernel on every row, inlined into one compiled function."""
    if arity == 1:

        @numba.njit(cache=False)
        def run1(a, out):
            for i in range(a.shape[0]):
                kernel(a[i], out[i])

        return run1

    @numba.njit(cache=False)
    def run2(a, b, out):
        for i in range(a.shape[0]):
            kernel(a[i], b[i], out[i])

    return run2


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=100_000)
    parser.add_argument("--repeats", type=int, default=15)
    args = parser.parse_args(argv)
    sys.path.insert(0, str(PACKAGE.parent))
    sys.path.insert(0, str(unchecked_copy()))
    checked = importlib.import_module("spatialkernels.numba")
    plain = importlib.import_module("unchecked.numba")
    rng = np.random.default_rng(0)
    print(f"{'kernel':<16}{'checked ns':>12}{'unchecked ns':>14}{'ratio':>8}")
    for name, (sizes, out_size) in KERNELS.items():
        ins = [rng.normal(size=(args.n, s)) for s in sizes]
        out = np.empty((args.n, out_size))
        runs = {
            "checked": loop(getattr(checked, name), len(sizes)),
            "unchecked": loop(getattr(plain, name), len(sizes)),
        }
        times: dict[str, list[float]] = {k: [] for k in runs}
        for fn in runs.values():
            fn(*ins, out)  # compile
        for _ in range(args.repeats):
            for key, fn in runs.items():  # interleaved, so drift hits both alike
                start = time.perf_counter()
                fn(*ins, out)
                times[key].append((time.perf_counter() - start) / args.n * 1e9)
        a, b = statistics.median(times["checked"]), statistics.median(times["unchecked"])
        print(f"{name:<16}{a:>12.2f}{b:>14.2f}{a / b:>8.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
