"""The pipeline that ``spatialgen build`` runs, stage by stage:

1. ``spec``      the operations (the catalogue, or a user's spec file)
2. ``lower``     sympy CSE, then expressions to three-address IR
3. ``optimize``  fold negation and doubling, number values, dead code, then
                 reassociate sums and products for depth (counts unchanged)
4. ``cost``      counts read off the optimized IR (paper's convention and the build's)
5. ``schedule``  each kernel on the paper's processors (and on ``--procs``)
6. ``emit``      every target renders its files from the same IR, and the
                 scheduled kernels, listings and JSON from the schedules
7. ``report``    the paper diff (catalogue builds)
8. ``write``     all files at once, atomically; or ``check`` them against the folder

Everything up to ``write`` happens in memory, so a failing build writes nothing.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

from spatialgen.catalogue import CATALOGUE
from spatialgen.cost import CONVENTIONS, PAPER
from spatialgen.emit import TARGETS, CostedKernel, EmitContext
from spatialgen.emit.scheduled import render_scheduled
from spatialgen.errors import UserError
from spatialgen.ir import Kernel
from spatialgen.lower import lower
from spatialgen.optimize import optimize
from spatialgen.paper import paper_processors
from spatialgen.parallel import parallel_figures
from spatialgen.puma import ik_component_counts, puma_operations
from spatialgen.reassociate import reassociate
from spatialgen.report import Cell, PaperDiff, catalogue_listing, render_report
from spatialgen.schedule import (
    PAPER_MACHINE,
    LatencyProfile,
    Schedule,
    list_schedule,
    optimal_schedule,
)
from spatialgen.spec import Operation, check_unique, load_spec_file

SCHEDULE_TIME_LIMIT = 10.0  # seconds of branch and bound per schedule
MARKER = ".spatialgen"  # names the folder as written by spatialgen build
IGNORED_PARTS = ("__pycache__",)
IGNORED_SUFFIXES = (".pyc", ".nbi", ".nbc")


class BuildError(UserError):
    """A build that cannot go ahead; the message says what to do."""


@dataclass(frozen=True)
class BuildConfig:
    """Everything a build depends on; nothing else (no environment) is read."""

    out: Path = Path("generated")
    targets: tuple[str, ...] = tuple(TARGETS)
    ops: tuple[str, ...] | None = None  # None: all
    convention: str = "paper"
    package: str = "spatialkernels"
    spec: Path | None = None  # a user spec file instead of the catalogue
    procs: int | None = None  # also schedule every kernel on this many processors


def default_operations() -> dict[str, Operation]:
    """The catalogue of Secs. 3-4 and the Puma 560 of Sec. 5 (default offsets)."""
    ops = dict(CATALOGUE)
    ops.update((op.name, op) for op in puma_operations())
    return ops


def compile_operation(op: Operation, convention: str = "paper") -> CostedKernel:
    """Lower, optimize and count one operation."""
    conv = CONVENTIONS[convention]
    pays = None if conv is PAPER else conv.reciprocal_pays
    kernel = reassociate(optimize(lower(op), pays))
    return CostedKernel(kernel, PAPER.count(kernel), conv.count(kernel))


def select_operations(config: BuildConfig) -> list[Operation]:
    """The operations a build covers, validated against the config."""
    if config.spec is not None:
        available = {op.name: op for op in load_spec_file(config.spec)}
        where = str(config.spec)
    else:
        available = default_operations()
        where = "the catalogue"
    if config.ops is None:
        return list(available.values())
    unknown = [name for name in config.ops if name not in available]
    if unknown:
        raise BuildError(
            f"unknown operation {', '.join(unknown)} in {where}; "
            f"`spatialgen ops` lists them (known: {', '.join(available)})"
        )
    return [available[name] for name in config.ops]


def check_config(config: BuildConfig) -> None:
    unknown = [t for t in config.targets if t not in TARGETS]
    if unknown or not config.targets:
        raise BuildError(
            f"unknown target {', '.join(unknown) or '(none given)'}; "
            f"choose from {', '.join(TARGETS)}"
        )
    if config.convention not in CONVENTIONS:
        raise BuildError(
            f"unknown cost convention {config.convention!r}; choose from {', '.join(CONVENTIONS)}"
        )
    if not config.package.isidentifier():
        raise BuildError(f"--package {config.package!r} is not a Python identifier")
    if config.procs is not None and config.procs < 1:
        raise BuildError(f"--procs must be a whole number of processors >= 1, not {config.procs}")


def schedule_kernel(
    kernel: Kernel, procs: int, profile: LatencyProfile = PAPER_MACHINE
) -> tuple[Schedule, bool]:
    """The exact optimum on ``procs`` processors when it is proved within the time
    limit, else the list schedule (so that a build never depends on timing).
    Returns the schedule and whether it is proved optimal."""
    best = optimal_schedule(kernel, procs, profile, time_limit=SCHEDULE_TIME_LIMIT)
    if best.proved:
        return best.schedule, True
    return list_schedule(kernel, procs, profile), False


def _schedules(kernels: list[CostedKernel], config: BuildConfig) -> list[tuple[Kernel, Schedule]]:
    """Each kernel on the paper's processors (where the paper schedules it) and on
    ``--procs``."""
    paper = paper_processors()
    entries = []
    for ck in kernels:
        counts = sorted({p for p in (paper.get(ck.kernel.name), config.procs) if p is not None})
        entries += [(ck.kernel, schedule_kernel(ck.kernel, p)[0]) for p in counts]
    return entries


@dataclass(frozen=True)
class Build:
    """A build in memory: its files, its kernels, and the paper diff (catalogue builds)."""

    files: dict[str, str]
    kernels: list[CostedKernel]
    cells: list[Cell]


def generate(config: BuildConfig) -> Build:
    """All files of a build, in memory, and what they came from."""
    check_config(config)
    ops = select_operations(config)
    check_unique(ops)
    kernels = [compile_operation(op, config.convention) for op in ops]
    ctx = EmitContext(config.package, config.convention)
    files: dict[str, str] = {}
    for name in config.targets:
        files.update(TARGETS[name].render(kernels, ctx))
    files.update(render_scheduled(_schedules(kernels, config), ctx, config.targets))
    files["ops.md"] = catalogue_listing(kernels, config.convention)
    cells: list[Cell] = []
    if config.spec is None:
        diff = paper_diff()
        files["report.md"] = render_report(diff)
        cells = diff.cells()
    files[MARKER] = (
        "This folder is written by `spatialgen build`; it replaces the folder whole.\n"
    )
    return Build(dict(sorted(files.items())), kernels, cells)


def compile_catalogue() -> dict[str, CostedKernel]:
    """Every catalogue operation, compiled under the paper's convention."""
    return {name: compile_operation(op) for name, op in CATALOGUE.items()}


def paper_diff() -> PaperDiff:
    """What the report sets beside the paper: counts, schedules, the Puma IK."""
    kernels = compile_catalogue()
    figures = parallel_figures({n: ck.kernel for n, ck in kernels.items()}, CATALOGUE)
    return PaperDiff(kernels, figures, ik_component_counts())


def _existing_files(root: Path) -> dict[str, bytes]:
    found: dict[str, bytes] = {}
    for path in sorted(root.rglob("*")):
        rel = path.relative_to(root)
        if path.is_dir() or any(p in IGNORED_PARTS for p in rel.parts):
            continue
        if path.suffix in IGNORED_SUFFIXES:
            continue
        found[rel.as_posix()] = path.read_bytes()
    return found


def stale_files(files: dict[str, str], out: Path) -> list[str]:
    """Files of ``out`` that differ from ``files``: changed, missing or extra."""
    have = _existing_files(out) if out.is_dir() else {}
    stale = [p for p, text in files.items() if have.get(p) != text.encode()]
    stale += [p for p in have if p not in files]
    return sorted(stale)


def write_atomically(files: dict[str, str], out: Path) -> None:
    """Replace ``out`` by exactly ``files``: written beside it, then swapped in.
    A failure before the swap leaves the previous folder as it was."""
    out = out.resolve()
    if out.exists() and not out.is_dir():
        raise BuildError(f"--out {out} is a file; give a folder")
    if out.is_dir() and any(out.iterdir()) and not (out / MARKER).exists():
        raise BuildError(
            f"--out {out} holds files that spatialgen did not write; "
            "give an empty or new folder (a build replaces its folder whole)"
        )
    parent = out.parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=parent))
    except OSError as exc:
        raise BuildError(f"cannot write to {parent}: {exc.strerror}; choose another --out") from exc
    try:
        for rel, text in files.items():
            path = tmp / rel
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(text, encoding="utf-8", newline="\n")
        os.chmod(tmp, 0o755)
        old = None
        if out.exists():
            old = parent / f".{out.name}.old-{os.getpid()}"
            out.rename(old)
        tmp.rename(out)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except OSError as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        raise BuildError(f"cannot write {out}: {exc.strerror}; choose another --out") from exc


def check(config: BuildConfig) -> list[str]:
    """The stale files of ``config.out`` (empty when it is up to date)."""
    return stale_files(generate(config).files, config.out)
