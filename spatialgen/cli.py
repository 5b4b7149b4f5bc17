"""The ``spatialgen`` command: build, check, report, ops, schedule.

Bad input (an unknown operation or target, a spec file that is missing, does
not import or is ill-formed, an unwritable folder) is one line on stderr and
exit status 2, with nothing written.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from spatialgen import pipeline, report
from spatialgen.cost import CONVENTIONS
from spatialgen.emit import TARGETS
from spatialgen.gantt import PlotError, check_plot_path, write_plot
from spatialgen.pipeline import BuildConfig, BuildError
from spatialgen.schedule import PROFILES, LatencyProfile, dag, load_profile
from spatialgen.spec import SpecError
from spatialgen.verify import VerificationError, verify_user_operations

EXIT_BAD_INPUT = 2
EXIT_FAILED = 1


class UsageError(Exception):
    """Bad command-line input, reported as one line and exit status 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]
        raise UsageError(f"{message} (see `{self.prog} --help`)")


def _names(text: str) -> tuple[str, ...]:
    return tuple(n.strip() for n in text.split(",") if n.strip())


def _processors(text: str) -> int:
    """A number of processors: a whole number >= 1."""
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1 or str(value) != text.strip():
        raise argparse.ArgumentTypeError(f"takes a whole number of processors >= 1, not {text!r}")
    return value


def _parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="spatialgen",
        description="Generate verified, costed kernels for rigid-body transforms "
        "(homogeneous transforms and quaternion/vector pairs) and compare their "
        "operation counts with Funda & Paul (1988).",
    )
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    b = sub.add_parser(
        "build",
        help="generate kernels, listings and the paper diff into a folder",
        description="Compile the catalogue (or a spec file) into Python, Numba and C "
        "kernels and write them, with ops.md and report.md, into --out. The folder "
        "is replaced whole, atomically; a failing build leaves it as it was.",
    )
    b.add_argument("--out", type=Path, default=Path("generated"),
                   help="output folder (default: generated)")  # fmt: skip
    b.add_argument("--targets", type=_names, default=tuple(TARGETS),
                   help=f"comma-separated targets (default: {','.join(TARGETS)})")  # fmt: skip
    b.add_argument("--ops", type=_names, default=None,
                   help="comma-separated operations (default: all)")  # fmt: skip
    b.add_argument("--spec", type=Path, default=None,
                   help="a Python file declaring your own operations (see README)")  # fmt: skip
    b.add_argument("--convention", default="paper", choices=sorted(CONVENTIONS),
                   help="cost convention to optimize for (default: paper)")  # fmt: skip
    b.add_argument("--package", default="spatialkernels",
                   help="name of the Python package and C files (default: spatialkernels)")
    b.add_argument("--check", action="store_true",
                   help="write nothing; exit 1 listing the files of --out that are stale")
    b.add_argument("--cases", type=int, default=2000,
                   help="random cases per kernel when verifying a --spec file (default 2000)")
    b.add_argument("--procs", type=_processors, default=None,
                   help="also schedule every kernel on P processors (the paper's P of each "
                   "operation is always scheduled)")  # fmt: skip

    sc = sub.add_parser(
        "schedule", help="schedule one operation on P processors",
        description="Schedule an operation on P processors (the paper's machine by default: "
        "one add or multiply per processor per cycle) and print the listing in the style of "
        "the paper's Procedures, with the bounds and whether the schedule is optimal.",
    )  # fmt: skip
    sc.add_argument("operation", help="an operation of the catalogue (see `spatialgen ops`)")
    sc.add_argument("--procs", type=_processors, required=True, help="processors, P >= 1")
    sc.add_argument("--profile", default="paper",
                    help=f"latency profile: {' or '.join(PROFILES)}, or a TOML file "
                    "(see spatialgen.schedule.load_profile)")  # fmt: skip
    sc.add_argument("--plot", type=Path, default=None,
                    help="draw a Gantt chart to FILE (.svg; .png needs matplotlib)")
    sc.add_argument("--json", action="store_true", help="print the schedule as JSON instead")

    r = sub.add_parser("report", help="print the paper diff",
                       description="Print the paper's figures beside the derived ones.")
    r.add_argument("--format", choices=("markdown", "json"), default="markdown")

    sub.add_parser(
        "bench", add_help=False, prefix_chars="\0",
        help="time the batched kernels against numpy and the copy floor (see `bench --help`)",
    ).add_argument("args", nargs="*")  # fmt: skip

    o = sub.add_parser("ops", help="list the operations with their counts",
                       description="List the catalogue (or a spec file) with counts.")
    o.add_argument("--spec", type=Path, default=None, help="a spec file instead")
    o.add_argument("--convention", default="paper", choices=sorted(CONVENTIONS))
    return p


def _build(args: argparse.Namespace) -> int:
    config = BuildConfig(
        out=args.out,
        targets=args.targets,
        ops=args.ops,
        convention=args.convention,
        package=args.package,
        spec=args.spec,
        procs=args.procs,
    )
    if args.check:
        stale = pipeline.check(config)
        if stale:
            print(f"{len(stale)} stale file(s) in {args.out}; run `spatialgen build`:")
            for path in stale:
                print(f"  {path}")
            return EXIT_FAILED
        print(f"{args.out} is up to date")
        return 0
    start = time.perf_counter()
    result = pipeline.generate(config)
    files, kernels = result.files, result.kernels
    if config.spec is not None:
        ops = pipeline.select_operations(config)
        for line in verify_user_operations(files, config.package, ops, config.targets, args.cases):
            print(line)
    pipeline.write_atomically(files, config.out)
    elapsed = time.perf_counter() - start
    width = max(len(ck.kernel.name) for ck in kernels)
    print(f"spatialgen build: {len(kernels)} kernels x {len(config.targets)} targets "
          f"({', '.join(config.targets)}) -> {config.out}/ ({len(files)} files, "
          f"{elapsed:.1f} s)")  # fmt: skip
    other = config.convention != "paper"
    column = max([len("cost (paper convention)")] + [len(ck.paper.summary()) for ck in kernels])
    rows = [("kernel", "cost (paper convention)", f"cost ({config.convention} convention)")]
    rows += [(ck.kernel.name, ck.paper.summary(), ck.counts.summary()) for ck in kernels]
    for name, paper, counts in rows:
        line = f"  {name:<{width}}  {paper:<{column}}  {counts if other else ''}"
        print(line.rstrip())
    if result.cells:
        cells = result.cells
        tally = {v: sum(c.verdict == v for c in cells) for v in ("match", "better", "worse")}
        print(f"paper diff: {len(cells)} cells, {tally['match']} match, {tally['better']} "
              f"better, {tally['worse']} worse -> {config.out}/report.md")  # fmt: skip
    return 0


def _report(args: argparse.Namespace) -> int:
    diff = pipeline.paper_diff()
    if args.format == "json":
        sys.stdout.write(report.report_json(diff))
    else:
        sys.stdout.write(report.render_report(diff))
    return 0


def _profile(name: str) -> LatencyProfile:
    if name in PROFILES:
        return PROFILES[name]
    if not Path(name).is_file():
        raise UsageError(
            f"no latency profile {name!r}: give {' or '.join(PROFILES)}, or a TOML file"
        )
    try:
        return load_profile(name)
    except ValueError as exc:
        raise UsageError(f"ill-formed latency profile: {exc}") from exc


def _schedule(args: argparse.Namespace) -> int:
    ops = pipeline.default_operations()
    if args.operation not in ops:
        raise UsageError(f"unknown operation {args.operation!r}; `spatialgen ops` lists them")
    profile = _profile(args.profile)
    if args.plot is not None:
        check_plot_path(args.plot)
    kernel = pipeline.compile_operation(ops[args.operation]).kernel
    schedule, proved = pipeline.schedule_kernel(kernel, args.procs, profile)
    if args.json:
        print(schedule.to_json())
    else:
        d = dag(kernel, profile)
        print(schedule.listing())
        verdict = "proved optimal" if proved else "a list schedule; the optimum is not proved"
        print(f"critical path {d.critical_path} cycles; bound max(critical path, work / P) on "
              f"{args.procs} processors: {d.lower_bound(args.procs)} cycles; this schedule: "
              f"{schedule.cycles} cycles, {verdict}")  # fmt: skip
    if args.plot is not None:
        try:
            write_plot(schedule, kernel, args.plot)
        except OSError as exc:
            raise UsageError(f"cannot write {args.plot}: {exc.strerror}") from exc
        print(f"Gantt chart -> {args.plot}", file=sys.stderr if args.json else sys.stdout)
    return 0


def _bench(args: argparse.Namespace) -> int:
    # imported here: the benchmark loads numba and compiles C, which the other
    # commands do not need
    from spatialgen import bench

    return bench.main(args.args)


def _ops(args: argparse.Namespace) -> int:
    config = BuildConfig(spec=args.spec, convention=args.convention)
    kernels = [
        pipeline.compile_operation(op, args.convention)
        for op in pipeline.select_operations(config)
    ]
    sys.stdout.write(report.catalogue_listing(kernels, args.convention))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    try:
        args = _parser().parse_args(argv)
        command = {"build": _build, "report": _report, "ops": _ops, "schedule": _schedule,
                   "bench": _bench}  # fmt: skip
        return command[args.command](args)
    except (UsageError, BuildError, SpecError, PlotError) as exc:
        print(f"spatialgen: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except VerificationError as exc:
        print(f"spatialgen: verification failed: {exc}", file=sys.stderr)
        return EXIT_FAILED
    except BrokenPipeError:  # the reader (head, less) stopped reading: not an error
        sys.stderr.close()
        return 0


if __name__ == "__main__":
    sys.exit(main())
