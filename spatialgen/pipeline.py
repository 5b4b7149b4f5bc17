"""The build, stage by stage; :func:`build` reads as the list:

1. ``spec``      the operations: the catalogue and the Puma 560, or a user's spec file
2. ``names``     every name the build would write is free (no clash, no reserved word)
3. ``compile``   the rewrite stage (a cheaper equivalent program under the declared
                 unit inputs; the catalogue's hand-derived forms skip it), lower
                 (sympy CSE -> IR), optimize (fold, number, dead code, reassociate
                 for depth), and count, once per operation
4. ``schedule``  each kernel on the paper's processors and on ``--procs``, once
5. ``emit``      every target prints every form of every kernel, and the listings
6. ``verify``    every written function, loaded from the files as written, against
                 its operation's independent reference
7. ``report``    ops.md, and the paper diff (catalogue builds), from the build's
                 kernels and schedules, with the naive catalogue through the rewrite
                 stage (each kernel checked against its reference; computed in a
                 second process from stage 3 on), and the published drift study and
                 its plot
8. ``write``     the folder replaced whole, atomically; or ``check``: compared with it

Every stage is a function from the previous stage's frozen result to the next;
nothing is written before stage 8, so a failing build leaves the folder as it was.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from spatialgen.aside import aside
from spatialgen.catalogue import CATALOGUE
from spatialgen.corrections import CORRECTIONS
from spatialgen.cost import CONVENTIONS, PAPER, CostedKernel, costed
from spatialgen.drift.published import PLOT as DRIFT_PLOT
from spatialgen.drift.published import SECTION as DRIFT_SECTION
from spatialgen.drift.published import published as published_drift
from spatialgen.emit import TARGETS, Emission, EmitContext, Unit, emit
from spatialgen.emit.base import FLOAT32, FLOAT64
from spatialgen.emit.batch import broadcast_markdown
from spatialgen.errors import UserError
from spatialgen.geometry import PAPER as PAPER_ARM
from spatialgen.geometry import Geometry, load_geometry
from spatialgen.ik_costs import arm_ik, ik_component_counts
from spatialgen.ir import Kernel
from spatialgen.lower import lower
from spatialgen.naive import NaturalRow, natural_rows, natural_section
from spatialgen.names import check_names
from spatialgen.optimize import optimize
from spatialgen.output import MARKER, stale, write_folder
from spatialgen.paper import paper_processors
from spatialgen.parallel import parallel_figures
from spatialgen.progress import stage
from spatialgen.puma import puma_operations
from spatialgen.reassociate import reassociate
from spatialgen.references import REFERENCES, puma_properties
from spatialgen.report import Cell, PaperDiff, catalogue_listing, fma_rows, render_report
from spatialgen.rewrite import search
from spatialgen.schedule import PAPER_MACHINE, LatencyProfile, Schedule, optimal_schedule
from spatialgen.scratch import scratch_folder
from spatialgen.spec import Operation, load_spec_file
from spatialgen.verify import Reference, verify

MAX_CASES = 1_000_000
ONE_TO_MANY_HEADING = (
    "## One operand broadcast: what the batch loops compute once\n\n"
    "The C `_batch` functions compute what depends on a broadcast input (stride 0) alone "
    "once per call; counted from the split of each kernel's IR that the loops print. The "
    "second table is the paper's own trade-off for one transform and N points (15 mul, "
    "15 add per point for a QV, 9 mul, 9 add for a matrix): from how many points "
    "converting the transform first pays. Where it does and the build has the route's "
    "kernels, the `_batch` function takes it from that count on (`qv_apply_batch` with T "
    "broadcast converts T to an HT once, then runs `ht_apply_batch`: the same results to "
    "rounding, not bit for bit).\n\n"
)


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
    c_prefix: str | None = None  # what every C symbol starts with; None: "<package>_"
    geometry: str = "paper"  # the Puma's arm: a preset (spatialgen.geometry.PRESETS) or TOML
    cases: int = 2000  # random cases per operation in verification
    seed: int = 0  # of the random inputs of verification and simulation


@dataclass(frozen=True)
class Build:
    """A build in memory: its files, its operations (as compiled: after the rewrite
    stage) and their kernels, what verification said, and the paper diff (catalogue
    builds)."""

    files: dict[str, str]
    operations: list[Operation]
    kernels: list[CostedKernel]
    verified: list[str]
    cells: list[Cell]


def build(config: BuildConfig) -> Build:
    """Run every stage once; nothing is written (see :func:`write` and :func:`check`)."""
    check_config(config)
    ops = select_operations(config)  # 1
    check_names(ops, config.package, config.c_prefix)  # 2
    if config.spec is None and config.ops is None:  # a catalogue build: the full report
        # the naive catalogue is rewritten in a second process while stages 3-6 run
        with aside(natural_rows) as naive_rows:
            return _build(config, ops, naive_rows)
    return _build(config, ops, None)


def _build(config: BuildConfig, ops: list[Operation],
           naive_rows: Callable[[], list[NaturalRow]] | None) -> Build:  # fmt: skip
    """Stages 3-7 of :func:`build`; the report's too where ``naive_rows`` is given."""
    with stage(f"compile {len(ops)} operations"):  # 3
        ops = [search(op) for op in ops]
        kernels = [compile_operation(op, config.convention) for op in ops]
        float32 = [compile_operation(op, config.convention, FLOAT32).kernel for op in ops]
    with stage("schedule"):  # 4
        units = schedule_kernels(kernels, float32, config.procs)
    ctx = EmitContext(config.package, config.convention, c_prefix=config.c_prefix)
    emission = emit(units, ctx, config.targets)  # 5
    with stage(f"verify {len(emission.entries)} functions"):  # 6
        verified = verify_emission(emission, ops, config)
    files = dict(emission.files)
    files["ops.md"] = catalogue_listing(kernels, config.convention)  # 7
    cells: list[Cell] = []
    if naive_rows is not None:
        paper = {ck.kernel.name: ck for ck in kernels} if config.convention == "paper" else (
            compile_catalogue())  # fmt: skip
        # the schedules are simulated on other inputs than verification's
        diff = paper_diff(paper, [s for u in units for s in u.schedules], config.seed + 7)
        with stage("rewrite the naive catalogue"):
            natural = natural_section(naive_rows())
        drift = published_drift()  # the full study is too long to run in a build
        broadcast = ONE_TO_MANY_HEADING + broadcast_markdown({ck.kernel.name: ck.kernel
                                                              for ck in kernels})  # fmt: skip
        files["report.md"] = "\n".join([render_report(diff), natural, broadcast,
                                        drift[DRIFT_SECTION]])  # fmt: skip
        files[DRIFT_PLOT] = drift[DRIFT_PLOT]
        cells = diff.cells()
    files[MARKER] = "This folder is written by `spatialgen build`; it replaces the folder whole.\n"
    return Build(dict(sorted(files.items())), ops, kernels, verified, cells)


def write(result: Build, config: BuildConfig) -> None:
    """Stage 8: replace ``config.out`` by exactly the build's files."""
    write_folder(result.files, config.out)


def check(result: Build, config: BuildConfig) -> list[str]:
    """Stage 8 without writing: the files of ``config.out`` that differ from the build's."""
    return stale(result.files, config.out)


def check_config(config: BuildConfig) -> None:
    """Reject a config that cannot build, before any work is done.

    Raises:
        UserError: what is wrong and what to give instead.
    """
    unknown = [t for t in config.targets if t not in TARGETS]
    if unknown or not config.targets:
        raise UserError(
            f"unknown target {', '.join(unknown) or '(none given)'}; "
            f"choose from {', '.join(TARGETS)}"
        )
    if config.ops is not None and not config.ops:
        raise UserError("--ops names no operation; name one or more, or leave --ops out")
    if config.convention not in CONVENTIONS:
        raise UserError(
            f"unknown cost convention {config.convention!r}; choose from {', '.join(CONVENTIONS)}"
        )
    if config.procs is not None and config.procs < 1:
        raise UserError(f"--procs must be a whole number of processors >= 1, not {config.procs}")
    if not 1 <= config.cases <= MAX_CASES:
        raise UserError(f"--cases must be from 1 to {MAX_CASES}, not {config.cases}")


def default_operations(geometry: Geometry = PAPER_ARM) -> dict[str, Operation]:
    """The catalogue of Secs. 3-4, the square-root-free renormalizations, and the
    Puma 560 of Sec. 5 built for ``geometry``."""
    ops = {**CATALOGUE, **CORRECTIONS}
    ops.update((op.name, op) for op in puma_operations(geometry))
    return ops


def select_operations(config: BuildConfig) -> list[Operation]:
    """Stage 1: the operations a build covers, validated against the config."""
    if config.spec is not None:
        available = {op.name: op for op in load_spec_file(config.spec)}
        where = str(config.spec)
    else:
        available = default_operations(load_geometry(config.geometry))
        where = "the catalogue"
    if config.ops is None:
        return list(available.values())
    unknown = [name for name in config.ops if name not in available]
    if unknown:
        raise UserError(
            f"unknown operation {', '.join(unknown)} in {where}; "
            f"`spatialgen ops` lists them (known: {', '.join(available)})"
        )
    return [available[name] for name in dict.fromkeys(config.ops)]


def compile_operation(
    op: Operation, convention: str = "paper", precision: str = FLOAT64
) -> CostedKernel:
    """Stage 3 for one operation: lower (with tolerances of ``precision``), optimize,
    reassociate for depth, count."""
    conv = CONVENTIONS[convention]
    pays = None if conv is PAPER else conv.reciprocal_pays
    return costed(reassociate(optimize(lower(op, precision), pays)), convention)


def schedule_kernel(
    kernel: Kernel, procs: int, profile: LatencyProfile = PAPER_MACHINE
) -> Schedule:
    """The exact optimum on ``procs`` processors where it is proved within the search
    budget, else the best schedule found (at worst the list schedule), flagged: the
    budget counts search steps, so the result never depends on the machine's speed."""
    return optimal_schedule(kernel, procs, profile).schedule


def schedule_kernels(
    kernels: Sequence[CostedKernel], float32: Sequence[Kernel], procs: int | None
) -> list[Unit]:
    """Stage 4: each kernel on the paper's processors (where the paper schedules it)
    and on ``procs``; with its float32 kernel, the unit the emitters print."""
    paper = paper_processors()
    units = []
    for ck, k32 in zip(kernels, float32, strict=True):
        counts = sorted({p for p in (paper.get(ck.kernel.name), procs) if p is not None})
        schedules = tuple(schedule_kernel(ck.kernel, p) for p in counts)
        units.append(Unit(ck, k32, schedules))
    return units


def references_of(ops: Sequence[Operation], geometry: Geometry = PAPER_ARM) -> dict[str, Reference]:
    """Each operation's independent reference: its own, or the catalogue's (the Puma's
    are properties of the arm the build compiles them for).

    Raises:
        UserError: an operation has none (a kernel that is not verified is not written).
    """
    known: dict[str, Reference] = {**REFERENCES, **puma_properties(geometry)}
    found: dict[str, Reference] = {}
    for op in ops:
        ref = op.reference or known.get(op.name)
        if ref is None:
            raise UserError(
                f"operation {op.name!r} has no reference: give @operation(reference=f), an "
                "independent numpy function of the inputs, so that its kernels can be verified"
            )
        found[op.name] = ref
    return found


def verify_emission(emission: Emission, ops: Sequence[Operation], config: BuildConfig) -> list[str]:
    """Stage 6: put the emitted files in a scratch folder, exactly as they will be
    written, and verify every function in them."""
    with scratch_folder(emission.files) as folder:
        refs = references_of(ops, load_geometry(config.geometry))
        # the folder is named by the files' content: the compiled C is kept in it
        return verify(folder, emission.entries, {op.name: op for op in ops}, refs,
                      config.package, config.cases, config.seed, keep_c=folder)  # fmt: skip


def compile_catalogue() -> dict[str, CostedKernel]:
    """The catalogue and the renormalizations compiled under the paper's convention
    (what the report counts)."""
    return {name: compile_operation(op) for name, op in {**CATALOGUE, **CORRECTIONS}.items()}


def paper_diff(
    kernels: Mapping[str, CostedKernel], schedules: Sequence[Schedule] = (), seed: int = 7
) -> PaperDiff:
    """Stage 7: what the report sets beside the paper, from the catalogue's kernels
    compiled under the paper's convention and the build's schedules (a figure
    schedules again only what the build has not)."""
    catalogue = {name: kernels[name] for name in CATALOGUE}
    known = {(s.kernel_name, s.P): s for s in schedules}
    plain = {n: ck.kernel for n, ck in catalogue.items()}
    figures = parallel_figures(plain, CATALOGUE, known, seed)
    puma = ik_component_counts(lambda op: compile_operation(op).paper)
    arms = [arm_ik(g, compile_operation, schedule_kernel)
            for g in (PAPER_ARM, load_geometry("puma560"))]  # fmt: skip
    return PaperDiff(catalogue, figures, puma, variants_of(kernels), arms, fma_rows(kernels))


def variants_of(kernels: Mapping[str, CostedKernel]) -> list[tuple[CostedKernel, CostedKernel]]:
    """(variant, the paper-counted kernel it stands in for): ``k_scaled`` for ``k``,
    ``k_first_order`` for ``k``."""
    pairs = []
    for name, ck in kernels.items():
        for suffix in ("_scaled", "_first_order"):
            base = name.removesuffix(suffix)
            if base != name and base in kernels:
                pairs.append((ck, kernels[base]))
    return pairs
