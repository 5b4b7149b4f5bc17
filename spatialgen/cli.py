"""The ``spatialgen`` command: build, check, report, ops, schedule, bench.

The command parses its arguments, calls the pipeline and maps errors to exit
statuses, nothing more: bad input of any kind (a flag, a spec file, a path, a
latency profile) is one line on stderr and exit status 2 with nothing written; a
verification failure is exit status 1; Ctrl-C is exit status 130.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from spatialgen import __version__, output, pipeline, report
from spatialgen.cost import CONVENTIONS
from spatialgen.emit import TARGETS
from spatialgen.errors import EXIT_INTERRUPTED, EXIT_USER, SpatialgenError, UserError
from spatialgen.gantt import check_plot_path, write_plot
from spatialgen.pipeline import BuildConfig
from spatialgen.rewrite import search
from spatialgen.schedule import PROFILES, LatencyProfile, dag, load_profile

EXIT_BAD_INPUT = EXIT_USER
EXIT_FAILED = 1


class UsageError(UserError):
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


def seed(text: str) -> int:
    """A seed of numpy's random generator: a whole number >= 0."""
    try:
        value = int(text)
    except ValueError:
        value = -1
    if value < 0 or str(value) != text.strip():
        raise argparse.ArgumentTypeError(f"takes a whole number >= 0, not {text!r}")
    return value


def add_plot_option(parser: argparse.ArgumentParser, flag: str, what: str) -> None:
    """The optional ``flag FILE`` to draw ``what`` to (checked by check_plot_path)."""
    parser.add_argument(flag, type=Path, default=None,
                        help=f"draw {what} to FILE (.svg; .png needs matplotlib)")  # fmt: skip


def _parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="spatialgen",
        description="Generate verified, costed kernels for rigid-body transforms "
        "(homogeneous transforms and quaternion/vector pairs) and compare their "
        "operation counts with Funda & Paul (1988).",
    )
    p.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    b = sub.add_parser(
        "build",
        help="generate kernels, listings and the paper diff into a folder",
        description="Compile the catalogue (or a spec file) into Python, Numba and C "
        "kernels and write them, with ops.md and report.md, into --out. The folder "
        "is replaced whole, atomically; a failing build leaves it as it was.",
    )
    b.add_argument("--out", type=Path, default=None,
                   help="output folder (default: generated; required with --spec)")  # fmt: skip
    b.add_argument("--targets", type=_names, default=tuple(TARGETS),
                   help=f"comma-separated targets (default: {','.join(TARGETS)})")  # fmt: skip
    b.add_argument("--ops", type=_names, default=None,
                   help="comma-separated operations (default: all)")  # fmt: skip
    b.add_argument("--spec", type=Path, default=None,
                   help="a Python file declaring your own operations (see README)")  # fmt: skip
    b.add_argument("--convention", default="paper", choices=sorted(CONVENTIONS),
                   help="cost convention to optimize for (default: paper)")  # fmt: skip
    b.add_argument(
        "--package",
        default="spatialkernels",
        help="name of the Python package and C files (default: spatialkernels)",
    )
    b.add_argument("--geometry", default="paper",
                   help="the Puma's arm: a preset (paper, puma560) or a TOML file "
                   "(default: paper, Eq. 35)")  # fmt: skip
    b.add_argument("--c-prefix", default=None,
                   help="what every exported C symbol starts with, so that the kernels "
                   "link beside code of your own (default: the package's name and _)")  # fmt: skip
    b.add_argument(
        "--check",
        action="store_true",
        help="write nothing; exit 1 listing the files of --out that are stale",
    )
    b.add_argument(
        "--cases",
        type=_cases,
        default=2000,
        help="random cases per operation in verification (default 2000)",
    )
    b.add_argument("--seed", type=seed, default=0,
                   help="seed of the random inputs of verification (default 0); the files "
                   "written do not depend on it")  # fmt: skip
    b.add_argument("--procs", type=_processors, default=None,
                   help="also schedule every kernel on P processors (the paper's P of each "
                   "operation is always scheduled)")  # fmt: skip

    sc = sub.add_parser(
        "schedule", help="schedule one operation on P processors",
        description="Schedule an operation on P processors (the paper's machine by default: "
        "one add or multiply per processor per cycle) and print the listing in the style of "
        "the paper's Procedures, with the bounds and whether the schedule is optimal.",
    )  # fmt: skip
    sc.add_argument(
        "operation", help="an operation of the catalogue or of --spec (see `spatialgen ops`)"
    )
    sc.add_argument(
        "--spec",
        type=Path,
        default=None,
        help="a Python file declaring your own operations (see README)",
    )
    sc.add_argument("--procs", type=_processors, required=True, help="processors, P >= 1")
    sc.add_argument("--profile", default="paper",
                    help=f"latency profile: {' or '.join(PROFILES)}, or a TOML file "
                    "(see spatialgen.schedule.load_profile)")  # fmt: skip
    add_plot_option(sc, "--plot", "a Gantt chart")
    sc.add_argument("--json", action="store_true", help="print the schedule as JSON instead")

    r = sub.add_parser(
        "report",
        help="print the paper diff",
        description="Print the paper's figures beside the derived ones.",
    )
    r.add_argument("--format", choices=("markdown", "json"), default="markdown")
    r.add_argument("--natural", action="store_true",
                   help="also compile the naive catalogue (every operation written from "
                   "the definitions) through the rewrite stage and print its section, "
                   "as report.md has it")  # fmt: skip

    sub.add_parser(
        "bench", add_help=False, prefix_chars="\0",
        help="time the batched kernels against numpy and the copy floor (see `bench --help`)",
    ).add_argument("args", nargs="*")  # fmt: skip

    sub.add_parser(
        "drift", add_help=False, prefix_chars="\0",
        help="measure how chains of compositions drift, and how often to renormalize "
        "(see `drift --help`)",
    ).add_argument("args", nargs="*")  # fmt: skip

    o = sub.add_parser(
        "ops",
        help="list the operations with their counts",
        description="List the catalogue (or a spec file) with counts.",
    )
    o.add_argument("--spec", type=Path, default=None, help="a spec file instead")
    o.add_argument("--convention", default="paper", choices=sorted(CONVENTIONS))
    return p


def _cases(text: str) -> int:
    """A number of random cases: a whole number from 1 to the pipeline's maximum."""
    try:
        value = int(text)
    except ValueError:
        value = 0
    if not 1 <= value <= pipeline.MAX_CASES or str(value) != text.strip():
        raise argparse.ArgumentTypeError(
            f"takes a whole number of cases from 1 to {pipeline.MAX_CASES}, not {text!r}"
        )
    return value


def _out(args: argparse.Namespace) -> Path:
    """The output folder: --out, or generated/ for the catalogue (a spec must name one,
    so that it never replaces the catalogue's folder)."""
    if args.out is not None:
        return Path(args.out)
    if args.spec is not None:
        raise UsageError("--spec needs --out: name the folder your kernels go to")
    return Path("generated")


def _build(args: argparse.Namespace) -> int:
    config = BuildConfig(
        out=_out(args),
        targets=args.targets,
        ops=args.ops,
        convention=args.convention,
        package=args.package,
        spec=args.spec,
        procs=args.procs,
        c_prefix=args.c_prefix,
        geometry=args.geometry,
        cases=args.cases,
        seed=args.seed,
    )
    keep = [config.spec] if config.spec is not None else []
    if not args.check:
        output.check_destination(config.out, keep=keep)  # before any work, and again on write
    start = time.perf_counter()
    result = pipeline.build(config)
    if args.check:
        stale = pipeline.check(result, config)
        if stale:
            print(f"{len(stale)} stale file(s) in {config.out}; run `spatialgen build`:")
            for path in stale:
                print(f"  {path}")
            sys.stdout.write(output.diff(result.files, config.out))
            return EXIT_FAILED
        print(f"{config.out} is up to date")
        return 0
    pipeline.write(result, config)
    elapsed = time.perf_counter() - start
    _summary(result, config, elapsed)
    return 0


def _summary(result: pipeline.Build, config: BuildConfig, elapsed: float) -> None:
    """What a build wrote: counts per kernel, verification, the paper diff's tally."""
    kernels = result.kernels
    width = max(len(ck.kernel.name) for ck in kernels)
    print(f"spatialgen build: {len(kernels)} kernels x {len(config.targets)} targets "
          f"({', '.join(config.targets)}) -> {config.out}/ ({len(result.files)} files, "
          f"{elapsed:.1f} s)")  # fmt: skip
    other = config.convention != "paper"
    column = max([len("cost (paper convention)")] + [len(ck.paper.summary()) for ck in kernels])
    rows = [("kernel", "cost (paper convention)", f"cost ({config.convention} convention)")]
    rows += [(ck.kernel.name, ck.paper.summary(), ck.counts.summary()) for ck in kernels]
    for name, paper, counts in rows:
        line = f"  {name:<{width}}  {paper:<{column}}  {counts if other else ''}"
        print(line.rstrip())
    print("verification (every function written, loaded from the files as written):")
    for line in result.verified:
        print(line)
    if result.cells:
        verdicts = report.tally(result.cells)
        print(f"paper diff: {sum(verdicts.values())} figures, {verdicts['match']} match, "
              f"{verdicts['better']} better, {verdicts['worse']} worse (a parallel row counts "
              f"once) -> {config.out}/report.md")  # fmt: skip


def _report(args: argparse.Namespace) -> int:
    diff = pipeline.paper_diff(pipeline.compile_catalogue())
    if args.format == "json":
        sys.stdout.write(report.report_json(diff))
    else:
        sys.stdout.write(report.render_report(diff))
    if args.natural:
        from spatialgen.naive import natural_rows, natural_section

        sys.stdout.write("\n" + natural_section(natural_rows()))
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
    config = BuildConfig(spec=args.spec)
    ops = {op.name: op for op in pipeline.select_operations(config)}
    if args.operation not in ops:
        where = args.spec or "the catalogue"
        raise UsageError(
            f"unknown operation {args.operation!r} in {where}; `spatialgen ops` lists them"
        )
    profile = _profile(args.profile)
    if args.plot is not None:
        check_plot_path(args.plot)
    kernel = pipeline.compile_operation(search(ops[args.operation])).kernel
    schedule = pipeline.schedule_kernel(kernel, args.procs, profile)
    if args.json:
        print(schedule.to_json())
    else:
        d = dag(kernel, profile)
        print(schedule.listing())
        verdict = "proved optimal" if schedule.proved else "the optimum is not proved"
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


def _drift(args: argparse.Namespace) -> int:
    # imported here: the study compiles kernels with numba, which the other commands
    # do not need
    from spatialgen.drift.cli import main

    return main(args.args)


def _ops(args: argparse.Namespace) -> int:
    config = BuildConfig(spec=args.spec, convention=args.convention)
    kernels = [
        pipeline.compile_operation(search(op), args.convention)
        for op in pipeline.select_operations(config)
    ]
    sys.stdout.write(report.catalogue_listing(kernels, args.convention))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    try:
        args = _parser().parse_args(argv)
        command = {"build": _build, "report": _report, "ops": _ops, "schedule": _schedule,
                   "bench": _bench, "drift": _drift}  # fmt: skip
        return command[args.command](args)
    except SpatialgenError as exc:
        kind = "verification failed" if exc.exit_status == EXIT_FAILED else "error"
        print(f"spatialgen: {kind}: {exc}", file=sys.stderr)
        return exc.exit_status
    except KeyboardInterrupt:
        print("spatialgen: interrupted; nothing was written", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:  # the reader (head, less) stopped reading: not an error
        sys.stderr.close()
        return 0


if __name__ == "__main__":
    sys.exit(main())
