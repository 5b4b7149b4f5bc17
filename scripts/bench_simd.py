#!/usr/bin/env python3
"""SIMD across elements in the C batch kernels: a git revision's ``_batch`` (its C with
its flags, and with the new flags) against the new blocked ``_batch`` and the
``_soa`` forms, float64 and float32, at N = 1e3 (in cache) and 1e6, every
contender of a kernel timed in turn, round by round,
printed as median ratios (the median over rounds of a contender's time over old
``_batch``'s in the same round). Beside them, the copy floor (memcpy of the kernel's
bytes, :meth:`spatialgen.bench.harness.Harness.floor_timer`) over old ``_batch``: no
form that reads its inputs and writes its outputs is much faster than that.

    python scripts/bench_simd.py [--new DIR/c] [--old REV] [--n 1000,1000000] [--rounds 15]

``--old`` is the revision whose ``_batch`` is the baseline (default HEAD; the
batch before issue 12's work is ``709e565^``, "today's batch" in its text).

Without ``--new`` the new C is built first (``spatialgen build --out`` a
temporary folder, 20-60 s). The new C is compiled with :data:`spatialgen.cbatch.FLAGS`,
the old one with its revision's ``FLAGS`` (what it shipped) and with the new ones (which let
GCC vectorize some of its loops too: -fno-math-errno).
Each timing is a loop in C (the bench's harness, ``spatialgen/bench/harness.c``,
calls the kernel ``reps`` times, so ctypes' overhead is not measured) over
contiguous operands: ``(n, size)`` arrays for ``_batch``, their component-major
transposes for ``_soa``.
"""

from __future__ import annotations

import argparse
import ast
import ctypes
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from spatialgen import cbatch
from spatialgen.bench.harness import Harness
from spatialgen.pipeline import default_operations
from spatialgen.samples import sample_inputs

REPO = Path(__file__).resolve().parents[1]
KERNELS = ("ht_apply", "qv_apply", "ht_compose", "qv_compose", "ht_apply_normalized",
           "qv_apply_normalized", "ht_compose_normalized", "qv_compose_normalized")  # fmt: skip
STEMS = ("spatialkernels.c", "spatialkernels.h", "spatialkernels_batch.c",
         "spatialkernels_batch.h")  # fmt: skip
PREFIX = "spatialkernels_"
SAMPLE_SECONDS = 0.002  # the time one measurement aims at

def _old_sources(folder: Path, rev: str) -> Path:
    """Revision ``rev``'s generated/c, written to ``folder``."""
    for stem in STEMS:
        text = subprocess.run(["git", "-C", str(REPO), "show", f"{rev}:generated/c/{stem}"],
                              capture_output=True, text=True, check=True).stdout  # fmt: skip
        (folder / stem).write_text(text)
    return folder


def _old_flags(rev: str) -> tuple[str, ...]:
    """``FLAGS`` of revision ``rev``'s spatialgen/cbatch.py."""
    text = subprocess.run(["git", "-C", str(REPO), "show", f"{rev}:spatialgen/cbatch.py"],
                          capture_output=True, text=True, check=True).stdout  # fmt: skip
    for node in ast.parse(text).body:
        if isinstance(node, ast.Assign) and any(
            isinstance(t, ast.Name) and t.id == "FLAGS" for t in node.targets
        ):
            return tuple(ast.literal_eval(node.value))
    raise SystemExit(f"no FLAGS in {rev}'s spatialgen/cbatch.py")


def _build_new(folder: Path) -> Path:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    subprocess.run([sys.executable, "-m", "spatialgen.cli", "build", "--out", str(folder)],
                   cwd=folder.parent, env=env, check=True, capture_output=True)  # fmt: skip
    return folder / "c"


class Contender:
    """One function of any of the libraries on one layout of the same operands, called
    from C by the bench's harness (``sg_time_batch``, ``sg_time_soa``)."""

    def __init__(self, bench: Harness, lib: ctypes.CDLL, symbol: str, soa: bool,
                 arrays: list[np.ndarray], nin: int, n: int) -> None:  # fmt: skip
        self.bench, self.soa, self.nin, self.n = bench, soa, nin, n
        self.fn = ctypes.cast(getattr(lib, symbol), ctypes.c_void_p)
        self.arrays = arrays  # kept alive: the harness reads their addresses
        self.ptrs = (ctypes.c_void_p * len(arrays))(*(a.ctypes.data for a in arrays))
        self.strides = (ctypes.c_ssize_t * len(arrays))(*(a.shape[1] for a in arrays))
        self.reps = 1

    def time(self, reps: int) -> float:
        """Seconds per element over ``reps`` calls."""
        lib = self.bench.lib
        if self.soa:
            t = lib.sg_time_soa(self.fn, len(self.arrays), self.n, self.ptrs, reps)
        else:
            t = lib.sg_time_batch(self.fn, self.nin, len(self.arrays) - self.nin, self.n,
                                  self.ptrs, self.strides, reps)  # fmt: skip
        if t < 0:
            raise ValueError(f"{len(self.arrays)} operands: not timed by the harness")
        return float(t) / (reps * self.n)


class Floor:
    """The copy floor of ``n`` elements of ``nread`` input and ``nwrite`` output bytes
    each, timed like a :class:`Contender`."""

    def __init__(self, bench: Harness, nread: int, nwrite: int, n: int) -> None:
        self.timer, self.n, self.reps = bench.floor_timer(nread * n, nwrite * n), n, 1

    def time(self, reps: int) -> float:
        """Seconds per element over ``reps`` copies."""
        return self.timer(reps) / (reps * self.n)


def _contenders(bench: Harness, libs: dict[str, ctypes.CDLL], name: str, n: int,
                f32: bool) -> dict[str, Contender | Floor]:  # fmt: skip
    op = default_operations()[name]
    dtype = np.float32 if f32 else np.float64
    x = sample_inputs(op, n, seed=n)
    ins = [x[p.name].astype(dtype) for p in op.inputs]
    aos = [*ins, *(np.zeros((n, p.layout.size), dtype) for p in op.outputs)]
    soa = [np.ascontiguousarray(a.T) for a in aos]
    batch, nin = f"{PREFIX}{name}_batch{'_f32' if f32 else ''}", len(ins)
    return {
        "old _batch": Contender(bench, libs["old"], batch, False, aos, nin, n),
        "old, new flags": Contender(bench, libs["old, new flags"], batch, False,
                                    [a.copy() for a in aos], nin, n),
        "new _batch": Contender(bench, bench.lib, batch, False, [a.copy() for a in aos],
                                nin, n),
        "_soa": Contender(bench, bench.lib, batch.replace("_batch", "_soa"), True, soa, nin,
                          n),
        "copy floor": Floor(bench, sum(a.nbytes for a in ins) // n,
                            sum(a.nbytes for a in aos[nin:]) // n, n),
    }  # fmt: skip


def measure(bench: Harness, libs: dict[str, ctypes.CDLL], name: str, n: int, f32: bool,
            rounds: int) -> dict[str, float]:  # fmt: skip
    """Each contender's median seconds per element, and (keys ``/ old``) the median
    over rounds of its time over old ``_batch``'s in the same round: the machine's
    load drifts between rounds, less within one."""
    cs = _contenders(bench, libs, name, n, f32)
    for c in cs.values():  # calibrate: reps for about SAMPLE_SECONDS, after a warm-up
        c.time(1)
        per = c.time(max(1, int(1e5 // n)))
        c.reps = max(1, int(SAMPLE_SECONDS / (per * n)))
    samples: dict[str, list[float]] = {k: [] for k in cs}
    for r in range(rounds):
        order = list(cs.items())
        order = order[r % len(order) :] + order[: r % len(order)]  # each goes first in turn
        for k, c in order:
            samples[k].append(c.time(c.reps))
    got = {k: statistics.median(v) for k, v in samples.items()}
    for k, v in samples.items():
        got[f"{k} / old"] = statistics.median(
            t / o for t, o in zip(v, samples["old _batch"], strict=True))  # fmt: skip
    return got


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--new", type=Path, default=None, help="the new build's c/ folder")
    parser.add_argument("--old", default="HEAD", help="the baseline's git revision")
    parser.add_argument("--n", default="1000,1000000", help="comma-separated element counts")
    parser.add_argument("--rounds", type=int, default=15, help="samples per figure (median)")
    parser.add_argument("--kernels", default=",".join(KERNELS))
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench-simd-") as tmp:
        root = Path(tmp)
        (root / "old").mkdir()
        started = time.perf_counter()
        new_dir = args.new or _build_new(root / "new")
        if args.new is None:
            print(f"built the new C in {time.perf_counter() - started:.0f} s")
        old_dir = _old_sources(root / "old", args.old)
        head = _old_flags(args.old)
        libs = {
            "old": ctypes.CDLL(str(cbatch.compile_library(root / "old", old_dir, flags=head))),
            "old, new flags": ctypes.CDLL(str(cbatch.compile_library(root / "old+", old_dir))),
        }
        # the new C, compiled with the bench's harness: its timers call every library's
        bench = Harness(source_dir=new_dir, eigen=False)
        print(f"new flags: {' '.join(cbatch.FLAGS)}\n{args.old}'s flags: {' '.join(head)}")
        print(
            "| kernel | N | precision | old _batch ns/element | old, new flags / old "
            "| new _batch / old | _soa / old | copy floor / old | f32 speed-up over f64 (old "
            "_batch, new _batch, _soa) |"
        )
        print("|---|---|---|---|---|---|---|---|---|")
        for n in (int(float(v)) for v in args.n.split(",")):
            for name in args.kernels.split(","):
                got = {f32: measure(bench, libs, name, n, f32, args.rounds)
                       for f32 in (False, True)}  # fmt: skip
                for f32, t in got.items():
                    over = ""
                    if f32:  # float64's time over float32's, each contender
                        over = ", ".join(f"{got[False][k] / t[k]:.2f}x"
                                         for k in ("old _batch", "new _batch", "_soa"))  # fmt: skip
                    print(f"| {name} | {n:g} | {'float32' if f32 else 'float64'} "
                          f"| {t['old _batch'] * 1e9:.2f} | {t['old, new flags / old']:.2f} "
                          f"| {t['new _batch / old']:.2f} "
                          f"({1 / t['new _batch / old']:.2f}x) | {t['_soa / old']:.2f} "
                          f"({1 / t['_soa / old']:.2f}x) | {t['copy floor / old']:.2f} "
                          f"({1 / t['copy floor / old']:.2f}x) | {over} |", flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
