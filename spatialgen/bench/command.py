"""The ``spatialgen bench`` command: measure, write the report and the chart.

main(argv) -> exit status        run(subject, ns, repeats, out) -> [Row]
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from collections.abc import Callable, Sequence
from contextlib import AbstractContextManager, nullcontext
from pathlib import Path

import numpy as np

from spatialgen import cbatch
from spatialgen.bench.charts import write_chart
from spatialgen.bench.harness import MAX_OPERANDS, Harness
from spatialgen.bench.measure import (
    BROADCAST,
    Row,
    measure_broadcast,
    measure_forms,
    measure_kernel,
    measure_pair,
)
from spatialgen.bench.predict import PredictionError, Predictions, predict
from spatialgen.bench.subject import Subject, catalogue, from_spec
from spatialgen.bench.tables import (
    PAIRS,
    broadcast_table_markdown,
    forms_table_markdown,
    htqv_markdown,
    spec_pairs_markdown,
    table_markdown,
)
from spatialgen.errors import EXIT_VERIFICATION, SpatialgenError, UserError
from spatialgen.output import writable_ancestor
from spatialgen.pipeline import default_operations
from spatialgen.progress import Progress, stage
from spatialgen.spec import Operation

DEFAULT_N = (1_000, 1_000_000)
DESCRIPTION = (
    "The benchmark of the batched kernels: nanoseconds per element of every kernel, "
    "HT against QV, on the machine at hand."
)


def run(
    subject: Subject, ns: Sequence[int], repeats: int, out: Path,
    sample_seconds: float = 0.02, echo: Callable[[str], None] = print,
) -> list[Row]:  # fmt: skip
    """Measure the kernels of ``subject`` at every N and write ``bench.md`` and the
    chart into ``out``; for the catalogue's kernels, where ``ht_apply`` or
    ``qv_apply`` is among them, also "one transform, N points" (its T broadcast,
    against loops that turn T into a matrix once), and where both kernels of an
    HT/QV pair are, the two timed interleaved at the smallest N and their cycles
    predicted from the assembly (:mod:`spatialgen.bench.predict`); for a spec's,
    each ``ht_<x>`` and ``qv_<x>`` timed interleaved, beside the ratio of their counts.

    Args:
        subject: the kernels timed (:mod:`spatialgen.bench.subject`).
        ns: the element counts.
        repeats: samples per figure (the figure is their median).
        out: the folder of the report (made if absent).
        sample_seconds: the minimum duration of one sample.
        echo: where the figures and the report are printed (a terminal's stderr also
            shows which kernel is being measured; see :mod:`spatialgen.progress`).

    Returns:
        The rows of the kernels (the broadcast rows are in the report only).

    Raises:
        UserError: the C sources are missing, there is no C compiler, the C does not
            compile, or a kernel has more operands than the harness calls.
    """
    ops = subject.ops
    for op in ops:
        if len(op.inputs) + len(op.outputs) > MAX_OPERANDS:
            raise UserError(f"{op.name} has {len(op.inputs) + len(op.outputs)} operands; the "
                            f"bench times kernels of at most {MAX_OPERANDS} (inputs and "
                            "outputs)")  # fmt: skip
    with stage("compiling the benchmark's C"):
        if subject.catalogue:
            harness = Harness(source_dir=subject.c_dir)
        else:
            assert subject.c_dir is not None  # a spec's build has its folder
            harness = Harness(eigen=False, spec_c=(subject.c_dir, subject.package))
    echo(harness.eigen_note)
    out.mkdir(parents=True, exist_ok=True)
    rows: list[Row] = []
    broadcast = [op for op in ops if op.name in BROADCAST] if subject.catalogue else []
    broadcast_rows: list[Row] = []
    pairs = _pairs(subject)
    pair_rows: list[Row] = []
    form_rows: list[Row] = []
    with Progress(len(ns) * (2 * len(ops) + len(broadcast)) + len(pairs), "bench") as bar:
        for n in ns:
            for op in ops:
                bar.start(f"{op.name} N={n:,}")
                row = measure_kernel(harness, subject, op, n, repeats, sample_seconds)
                rows.append(row)
                bar.clear()  # the figures' line replaces it
                echo(f"  {op.name:24s} N={n:<9,} C {row.figures['C'].text():>7} ns  numba "
                     f"{row.figures['numba'].text():>7} ns  floor "
                     f"{row.figures['floor'].text():>7} ns")  # fmt: skip
            for op in ops:
                bar.start(f"{op.name}'s batched forms, float64 and float32, N={n:,}")
                row = measure_forms(harness, subject, op, n, repeats, sample_seconds)
                form_rows.append(row)
                bar.clear()
                echo(f"  {op.name:24s} N={n:<9,} C f64/f32 {row.ratio('C', 'C f32'):.2f}  "
                     f"C batch/soa {row.ratio('C', 'C soa'):.2f}  "
                     f"numba f64/f32 {row.ratio('numba', 'numba f32'):.2f}  "
                     f"C soa/floor {row.ratio('C soa', 'floor'):.2f}")  # fmt: skip
            for op in broadcast:
                bar.start(f"{op.name}, T broadcast, N={n:,}")
                row = measure_broadcast(harness, op, n, repeats, sample_seconds)
                broadcast_rows.append(row)
                bar.clear()
                echo(f"  {row.kernel:24s} N={n:<9,} C {row.figures['C'].text():>7} ns  hand "
                     f"matrix {row.figures['hand C'].text():>7} ns  C/hand "
                     f"{row.ratio('C', 'hand C'):.2f}")  # fmt: skip
        for ht, qv in pairs:  # in cache, where the predictions apply
            bar.start(f"{ht.name} and {qv.name} interleaved, N={min(ns):,}")
            pair_rows.append(measure_pair(harness, subject, ht, qv, min(ns), repeats,
                                          sample_seconds))  # fmt: skip
            bar.clear()
    text = ["# spatialgen benchmark", "",
            f"Machine: {os.cpu_count()} cores; C flags `{' '.join(cbatch.FLAGS)}`; "
            f"numpy {np.__version__}; {harness.eigen_note}; {repeats} samples per figure "
            "(median). Nanoseconds per element, one thread, float64 where no column says "
            "f32.", ""]  # fmt: skip
    text += [subject.description, ""]
    for n in ns:
        text.append(table_markdown([r for r in rows if r.n == n], f"N = {n:,}", subject.counts))
    if broadcast_rows:
        text.append(broadcast_table_markdown(broadcast_rows))
    text.append(forms_table_markdown(form_rows))
    predictions = _predictions(subject, pairs, min(ns))
    if subject.catalogue:  # the pairs of the paper's comparison
        text.append(htqv_markdown(rows, predictions, pair_rows))
    else:
        text.append(spec_pairs_markdown(rows, pair_rows, subject.counts, predictions))
    report = "\n".join(text)
    (out / "bench.md").write_text(report)
    with stage("drawing the chart"):
        chart = write_chart(rows, out)
    echo(report)
    echo(f"written: {out / 'bench.md'}, {chart}")
    return rows


def _pairs(subject: Subject) -> list[tuple[Operation, Operation]]:
    """The HT/QV pairs timed interleaved: the paper's comparison for the catalogue
    (both kernels of a pair measured), for a spec each ``ht_<x>`` beside a ``qv_<x>``."""
    by_name = {op.name: op for op in subject.ops}
    if subject.catalogue:
        names = [(ht, qv) for _, ht, qv, _ in PAIRS]
    else:
        names = [(ht, "qv_" + ht[3:]) for ht in by_name if ht.startswith("ht_")]
    return [(by_name[ht], by_name[qv]) for ht, qv in names if {ht, qv} <= set(by_name)]


def _predictions(subject: Subject, pairs: Sequence[tuple[Operation, Operation]],
                 n: int) -> Predictions | None:  # fmt: skip
    """The predicted cycles of the kernels of every HT/QV pair measured (None if there
    is none); a prediction that fails is a note in the report, not a failed bench."""
    if not pairs:
        return None
    with stage("predicting from the assembly"):
        try:
            paired = {op.name for pair in pairs for op in pair}
            return predict([op for op in subject.ops if op.name in paired], n, subject.c_dir,
                           subject.package)  # fmt: skip
        except PredictionError as exc:
            return Predictions(n, note=f"none made: {exc}")


def main(argv: Sequence[str] | None = None) -> int:
    """The ``spatialgen bench`` command; bad input or a missing prerequisite is one
    line on stderr and exit status 2.

    Args:
        argv: the arguments after ``bench`` (default: ``sys.argv[1:]``).
    """
    parser = argparse.ArgumentParser(prog="spatialgen bench", description=DESCRIPTION)
    parser.add_argument("--n", default=",".join(map(str, DEFAULT_N)),
                        help="comma-separated element counts (default: 1000,1000000)")  # fmt: skip
    parser.add_argument("--repeats", type=int, default=9, help="samples per figure (median)")
    parser.add_argument("--sample-seconds", type=float, default=0.02,
                        help="minimum duration of one sample")  # fmt: skip
    parser.add_argument("--ops", default=None, help="comma-separated kernels (default: all)")
    parser.add_argument("--spec", type=Path, default=None, metavar="FILE",
                        help="time the operations of this spec file instead (see README: they "
                             "are built and verified into a temporary folder first)")  # fmt: skip
    parser.add_argument("--out", type=Path, default=Path("bench"), help="folder for the report")
    parser.add_argument("--c-dir", type=Path, default=None,
                        help="the generated C to measure, e.g. DIR/c of `spatialgen build "
                             "--out DIR` (default: the installed or checkout's generated/c)",
                        )  # fmt: skip
    args = parser.parse_args(argv)
    try:
        ns = [int(x) for x in args.n.split(",") if x]
    except ValueError:
        print(f"spatialgen bench: --n {args.n!r} is not a list of integers", file=sys.stderr)
        return 2
    names = [x.strip() for x in args.ops.split(",") if x.strip()] if args.ops is not None else None
    problem = _bad_arguments(ns, args.repeats, args.sample_seconds, args.out, names)
    if problem is None and args.spec is not None and args.c_dir is not None:
        problem = "--c-dir times a catalogue build's C, --spec builds its own; give one of them"
    if problem:
        print(f"spatialgen bench: {problem}", file=sys.stderr)
        return 2
    try:
        with _subject(args.spec, names, args.c_dir) as subject:
            run(subject, ns, args.repeats, args.out, args.sample_seconds)
    except SpatialgenError as exc:  # bad input, or a spec's kernel failing verification
        kind = "verification failed: " if exc.exit_status == EXIT_VERIFICATION else ""
        print(f"spatialgen bench: {kind}{exc}", file=sys.stderr)
        return exc.exit_status
    except MemoryError:
        print(f"spatialgen bench: not enough memory for the operands at N = {max(ns):,}; "
              "give a smaller --n", file=sys.stderr)  # fmt: skip
        return 2
    except OSError as exc:  # e.g. the report's folder went away or became read-only meanwhile
        where = f": {exc.filename}" if exc.filename else ""
        print(f"spatialgen bench: {exc.strerror or exc}{where}", file=sys.stderr)
        return 2
    return 0


def _subject(spec: Path | None, names: Sequence[str] | None,
             c_dir: Path | None) -> AbstractContextManager[Subject]:  # fmt: skip
    """The kernels to time: the spec's, built for the run, or the catalogue's."""
    if spec is not None:
        return from_spec(spec, names)
    return nullcontext(catalogue(names if names is not None else list(default_operations()),
                                 c_dir))  # fmt: skip


def _bad_arguments(ns: Sequence[int], repeats: int, sample_seconds: float, out: Path,
                   names: Sequence[str] | None) -> str | None:  # fmt: skip
    """What is wrong with the bench's arguments, checked before anything is built or
    timed (a report that cannot be written would be found after minutes of timing)."""
    if names is not None and not names:
        return "--ops names no kernel; name one or more, or leave --ops out"
    if not ns or min(ns) < 1:
        return "--n takes element counts of at least 1, e.g. --n 1000,1000000"
    if repeats < 1:
        return f"--repeats {repeats}: take at least 1 sample per figure"
    if not math.isfinite(sample_seconds) or not 0 <= sample_seconds <= 60:
        return f"--sample-seconds {sample_seconds}: give a duration from 0 to 60 seconds"
    if os.path.lexists(out) and not out.is_dir():
        return f"--out {out} is a file, not a folder; give a folder for the report"
    ancestor, writable = writable_ancestor(out.absolute())  # out itself, if it exists
    if not writable:
        return f"cannot write --out {out}: {ancestor} is not a writable folder"
    return None
