#!/usr/bin/env python3
"""What the wheel's two batch libraries cost against the bench's own build: the
wheel of this checkout is built (or an unpacked one given), and each kernel's
``_batch`` from its portable ``_cbatch`` and its ``_cbatch_avx2`` is timed beside
the same C compiled with the bench's flags (``-march=native``), interleaved round by
round as ``spatialgen bench`` does. Prints the medians and the medians of the
rounds' ratios.

    python scripts/bench_wheel.py [--site DIR] [--n 1000,1000000] [--rounds 9]
"""

from __future__ import annotations

import argparse
import ctypes
import importlib.machinery
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

import numpy as np

from spatialgen import cbatch
from spatialgen.bench.harness import Harness
from spatialgen.bench.measure import Row
from spatialgen.bench.measure import _sample as sample  # the bench's interleaved rounds
from spatialgen.pipeline import default_operations
from spatialgen.samples import sample_inputs

REPO = Path(__file__).resolve().parents[1]
KERNELS = ("ht_apply", "qv_apply", "ht_compose", "qv_compose", "ht_inverse", "qv_inverse",
           "qv_compose_normalized", "ht_from_qv")  # fmt: skip
SAMPLE_SECONDS = 0.02


def unpacked_wheel(folder: Path) -> Path:
    """This checkout's wheel, built with pip and unpacked into ``folder``."""
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w",
                    str(folder), str(REPO)], check=True)  # fmt: skip
    (wheel,) = folder.glob("spatialgen-*.whl")
    with zipfile.ZipFile(wheel) as z:
        z.extractall(folder / "site")
    return folder / "site"


def library(site: Path, stem: str) -> ctypes.CDLL:
    for suffix in importlib.machinery.EXTENSION_SUFFIXES:
        path = site / "spatialkernels" / f"{stem}{suffix}"
        if path.is_file():
            return ctypes.CDLL(str(path))
    raise SystemExit(f"no spatialkernels/{stem} in {site}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--site", type=Path, default=None, help="an unpacked wheel")
    parser.add_argument("--n", default="1000,1000000")
    parser.add_argument("--rounds", type=int, default=9)
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="bench-wheel-") as tmp:
        site = args.site or unpacked_wheel(Path(tmp))
        libs = {"portable": library(site, "_cbatch"), "avx2": library(site, "_cbatch_avx2")}
        harness = Harness(eigen=False)
        ops = default_operations()
        print("| kernel | N | portable ns | avx2 ns | -march=native ns | portable/avx2 "
              "| avx2/native |")  # fmt: skip
        print("|---|---|---|---|---|---|---|")
        for n in (int(x) for x in args.n.split(",")):
            for name in KERNELS:
                op = ops[name]
                inputs = sample_inputs(op, n)
                arrays = [inputs[p.name] for p in op.inputs]
                arrays += [np.empty((n, p.layout.size)) for p in op.outputs]
                symbol = f"{cbatch.PACKAGE}_{name}_batch"
                timers = {k: harness.batch_timer(symbol, arrays, len(op.inputs), library=lib)
                          for k, lib in libs.items()}  # fmt: skip
                timers["native"] = harness.batch_timer(symbol, arrays, len(op.inputs))
                row = Row(name, n, 0, sample(timers, n, args.rounds, SAMPLE_SECONDS), {})
                med = {k: f.median for k, f in row.figures.items()}
                print(f"| {name} | {n:,} | {med['portable']:.2f} | {med['avx2']:.2f} | "
                      f"{med['native']:.2f} | {row.ratio('portable', 'avx2'):.2f} | "
                      f"{row.ratio('avx2', 'native'):.2f} |")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
