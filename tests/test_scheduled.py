"""Scheduled kernels (the scheduled forms of spatialgen.emit) and Gantt charts (spatialgen.gantt).

Every catalogue kernel, reassociated, is scheduled on 1 and 3 processors, on the
paper's processor count where the paper gives one (Sec. 4.3-4.4), and on the
fewest processors that reach its critical path. All of them are rendered once,
into one module per target; each scheduled kernel must then agree with the
independent references and with the schedule simulator, print its statements in
the schedule's order, and come with its listing, JSON and chart.
"""

from __future__ import annotations

import functools
import importlib
import json
import re
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from spatialgen import gantt
from spatialgen.catalogue import CATALOGUE
from spatialgen.cost import costed
from spatialgen.emit import EmitContext, Unit, emit
from spatialgen.emit.body import scheduled_name
from spatialgen.gantt import CRITICAL, PlotError, critical_path, gantt_svg, write_plot
from spatialgen.ir import Kernel
from spatialgen.paper import NORMALIZED_STAGES, paper_processors
from spatialgen.pipeline import compile_operation
from spatialgen.reassociate import reassociate
from spatialgen.samples import sample_inputs as sample
from spatialgen.schedule import (
    Schedule,
    ScheduleError,
    dag,
    list_schedule,
    min_processors,
    simulate,
)
from spatialgen.verify import (
    TOLERANCE,
    c_kernel,
    load_c,
    package_alias,
    relative_error,
    run_kernel,
)

try:
    from spatialgen.references import REFERENCES
except ImportError:  # pragma: no cover - the references module is optional here
    REFERENCES = None

PACKAGE = "spatialkernels"
CASES = 500
NAMES = list(CATALOGUE)
TARGETS = ("python", "numba", "c")

PAPER_PROCS = paper_processors()


@functools.cache
def kernel(name: str) -> Kernel:
    return reassociate(compile_operation(CATALOGUE[name]).kernel)


@functools.cache
def schedules(name: str) -> tuple[Schedule, ...]:
    """The schedules of one kernel, fewest processors first, each P once."""
    k = kernel(name)
    m = min_processors(k)
    found = {p: list_schedule(k, p) for p in {1, 3, PAPER_PROCS.get(name, 1)}}
    found[m.P] = m.schedule
    return tuple(found[p] for p in sorted(found))


def units(names: list[str] = NAMES) -> list[Unit]:
    return [Unit(costed(kernel(n)), kernel(n), schedules(n)) for n in names]


def render(names: list[str] = NAMES, targets: tuple[str, ...] = TARGETS) -> dict[str, str]:
    return emit(units(names), EmitContext(PACKAGE, "paper"), targets).files


@pytest.fixture(scope="module")
def files() -> dict[str, str]:
    return render()


@pytest.fixture(scope="module")
def built(files: dict[str, str], tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("scheduled")
    for rel, text in files.items():
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return root


@pytest.fixture(scope="module")
def loaded(built: Path) -> dict[str, Callable[[str], Callable[..., None]]]:
    """Per target: the scheduled kernel of a name, by ``<kernel>_p<P>``."""
    with package_alias(built, PACKAGE) as alias:
        python = importlib.import_module(f"{alias}.scheduled")
        numba = importlib.import_module(f"{alias}.scheduled_numba")
    lib = load_c([built / "c" / f"{PACKAGE}_scheduled.c"], f"{PACKAGE}_scheduled")

    def c(name: str) -> Callable[..., None]:
        return c_kernel(lib, f"{PACKAGE}_{name}", CATALOGUE[name.rsplit("_p", 1)[0]])

    return {
        "python": lambda name: getattr(python, name),
        "numba": lambda name: getattr(numba, name),
        "c": c,
    }


@functools.cache
def cases(name: str) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Random inputs (n, size) and the wanted outputs (n, size) by port."""
    op = CATALOGUE[name]
    inputs = sample(op, CASES, seed=100 + NAMES.index(name))
    if "axis_angle" in name:  # the axis must be a unit vector
        inputs["k"] /= np.linalg.norm(inputs["k"], axis=1, keepdims=True)
    if REFERENCES is not None:
        result = REFERENCES[name](*[inputs[p.name] for p in op.inputs])
        parts = result if len(op.outputs) > 1 else (result,)
        want = {p.name: np.asarray(x) for p, x in zip(op.outputs, parts, strict=True)}
    else:  # pragma: no cover - fall back on the committed sequential kernels
        import spatialkernels.python as sequential

        want = run_kernel(getattr(sequential, name), op, inputs)
    return inputs, want


# ---- (a) numbers: references and simulator ------------------------------------------------


@pytest.mark.parametrize("target", TARGETS)
@pytest.mark.parametrize("name", NAMES)
def test_scheduled_kernel_matches_reference_and_simulator(
    name: str, target: str, loaded: dict[str, Callable[[str], Callable[..., None]]]
) -> None:
    op, k = CATALOGUE[name], kernel(name)
    inputs, want = cases(name)
    for s in schedules(name):
        fn = loaded[target](scheduled_name(k, s.P))
        got = run_kernel(fn, op, inputs)
        sim = simulate(s, {p: x.T for p, x in inputs.items()})
        for port in op.outputs:
            where = f"{scheduled_name(k, s.P)} ({target}) {port.name}"
            assert relative_error(got[port.name], want[port.name]) <= TOLERANCE, where
            assert relative_error(got[port.name], sim[port.name].T) <= TOLERANCE, where


def test_processor_counts_cover_the_paper() -> None:
    assert set(NORMALIZED_STAGES) <= set(PAPER_PROCS)
    assert PAPER_PROCS["ht_apply"] == 9 and PAPER_PROCS["qv_compose_normalized"] == 22
    for name in NAMES:
        ps = [s.P for s in schedules(name)]
        assert {1, 3, PAPER_PROCS.get(name, 1)} <= set(ps), name


# ---- (b) the statements follow the schedule ------------------------------------------------

_CYCLE = re.compile(r"^\s*(#|//) cycle (\d+): (\d+) busy$")
_ISSUED = re.compile(r"^\s*(?:const (?:double|int) )?(_t\d+) = .*  (?:#|//) P(\d+)$")


def _function(text: str, start: str, end: str) -> list[str]:
    """The lines of one function, from the line starting with ``start`` up to the
    next line starting with ``end``."""
    lines = text.splitlines()
    i = next(n for n, line in enumerate(lines) if line.startswith(start))
    j = next((n for n in range(i + 1, len(lines)) if lines[n].startswith(end)), len(lines))
    return lines[i:j]


def _blocks(lines: list[str]) -> list[tuple[int, int, list[tuple[str, int]]]]:
    """(cycle, busy, [(temp, processor)...]) in the order printed."""
    blocks: list[tuple[int, int, list[tuple[str, int]]]] = []
    for line in lines:
        if m := _CYCLE.match(line):
            blocks.append((int(m[2]), int(m[3]), []))
        elif m := _ISSUED.match(line):
            assert blocks, f"issued before any cycle: {line}"
            blocks[-1][2].append((m[1], int(m[2])))
    return blocks


def _expected(s: Schedule) -> list[tuple[int, int, list[tuple[str, int]]]]:
    by_cycle: dict[int, list[tuple[str, int]]] = {c: [] for c in range(1, s.cycles + 1)}
    for slot in sorted(s.slots, key=lambda x: (x.cycle, x.processor)):
        by_cycle[slot.cycle].append((f"_t{slot.instr.dest.id}", slot.processor))
    return [(c, len(v), v) for c, v in sorted(by_cycle.items()) if v]  # idle runs: one line


@pytest.mark.parametrize("name", NAMES)
def test_statements_follow_the_schedule(name: str, files: dict[str, str]) -> None:
    k = kernel(name)
    for s in schedules(name):
        fn = scheduled_name(k, s.P)
        for rel, start, end in (
            (f"python/{PACKAGE}/scheduled.py", f"def {fn}(", "def "),
            (f"python/{PACKAGE}/scheduled_numba.py", f"def {fn}(", "@_jit"),
            (f"c/{PACKAGE}_scheduled.c", f"void {PACKAGE}_{fn}(", "}"),
        ):
            got = _blocks(_function(files[rel], start, end))
            assert got == _expected(s), f"{fn} in {rel}"


def test_free_scalings_follow_their_operand(files: dict[str, str]) -> None:
    """qv_apply doubles products: each doubling right after the block of its operand."""
    k = kernel("qv_apply")
    s = schedules("qv_apply")[0]
    lines = _function(files[f"python/{PACKAGE}/scheduled.py"], f"def qv_apply_p{s.P}(", "def ")
    cycle, computed = 0, {}
    for line in lines:
        if m := _CYCLE.match(line):
            cycle = int(m[2])
        elif m := re.match(r"^\s*(_t\d+) = (.*)  # (P\d+|free)$", line):
            computed[m[1]] = cycle
            if m[3] == "free":
                (operand,) = re.findall(r"_t\d+", m[2])
                assert computed[operand] == cycle, line  # printed in the same block
    assert sum("# free" in line for line in lines) == len(s.free) > 0
    assert len(k.body) == len(computed)


# ---- (c) listings and JSON --------------------------------------------------------------


@pytest.mark.parametrize("name", NAMES)
def test_listing_and_json_files(name: str, files: dict[str, str]) -> None:
    k = kernel(name)
    for s in schedules(name):
        stem = f"schedules/{scheduled_name(k, s.P)}"
        listing = files[f"{stem}.txt"]
        assert listing.startswith("# Generated by spatialgen")
        assert s.listing() in listing
        data = json.loads(files[f"{stem}.json"])
        assert (data["kernel"], data["processors"], data["cycles"]) == (name, s.P, s.cycles)
        assert len(data["slots"]) == len(s.slots)
        for slot in data["slots"]:
            assert set(slot) >= {"instruction", "op", "operands", "cycle", "processor"}
            assert 1 <= slot["processor"] <= s.P and 1 <= slot["cycle"] <= s.cycles


def test_files_and_output_are_deterministic(files: dict[str, str]) -> None:
    expected = {f"python/{PACKAGE}/scheduled.py", f"python/{PACKAGE}/scheduled_numba.py"}
    expected |= {f"c/{PACKAGE}_scheduled.h", f"c/{PACKAGE}_scheduled.c"}
    for u in units():
        k = u.costed.kernel
        expected |= {f"schedules/{scheduled_name(k, s.P)}.{ext}" for s in u.schedules
                     for ext in ("txt", "json")}  # fmt: skip
    assert expected <= set(files)
    assert render() == files
    only_c = render(NAMES[:2], ("c",))
    assert not any(p.startswith("python/") for p in only_c)


def test_docs_state_schedule_and_paper_counts(files: dict[str, str]) -> None:
    text = files[f"python/{PACKAGE}/scheduled.py"]
    assert "qv_apply as scheduled on 9 processors" in text
    assert "Schedule: P = 9, 5 cycles (paper latencies)" in text
    assert "Cost (paper convention): 15 mul, 15 add." in text
    assert "from ._jit import jit as _jit" in files[f"python/{PACKAGE}/scheduled_numba.py"]
    assert 'cached(numba.njit, fn, error_model="numpy", forceinline=True)' in files[
        f"python/{PACKAGE}/_jit.py"
    ]


def test_header_compiles_as_cpp(built: Path) -> None:
    gxx = shutil.which("g++") or shutil.which("c++")
    if gxx is None:
        pytest.skip("no C++ compiler")
    source = built / "use.cpp"
    source.write_text(f'#include "{PACKAGE}_scheduled.h"\nint main() {{ return 0; }}\n')
    flags = ["-std=c++11", "-Wall", "-Wextra", "-Wpedantic", "-Werror", "-fsyntax-only"]
    done = subprocess.run(
        [gxx, *flags, "-I", str(built / "c"), str(source)], capture_output=True, text=True
    )
    assert done.returncode == 0, done.stderr


def test_mismatched_or_repeated_schedules_are_refused() -> None:
    apply, inverse = kernel("qv_apply"), kernel("qv_inverse")
    ctx = EmitContext(PACKAGE, "paper")
    with pytest.raises(ScheduleError):
        emit([Unit(costed(apply), apply, (list_schedule(inverse, 2),))], ctx, TARGETS)
    s = list_schedule(apply, 2)
    with pytest.raises(ValueError, match="qv_apply_p2"):
        Unit(costed(apply), apply, (s, s))


# ---- (d) Gantt charts --------------------------------------------------------------------


@pytest.mark.parametrize("name", NAMES)
def test_svg_has_a_box_per_slot_and_marks_the_critical_path(name: str) -> None:
    k = kernel(name)
    path = critical_path(dag(k))
    assert len(path) == (dag(k).critical_path if k.body else 0)  # paper machine: 1 per cycle
    for s in schedules(name):
        svg = gantt_svg(s, k)
        assert svg == gantt_svg(s, k)
        root = ET.fromstring(svg)
        rects = [r for r in root.iter("{http://www.w3.org/2000/svg}rect")]
        slots = [r for r in rects if "slot" in r.get("class", "").split()]
        critical = [r for r in slots if "critical" in r.get("class", "").split()]
        assert len(slots) == len(s.slots)
        assert len(critical) == len(path)
        assert all(r.get("stroke") == CRITICAL for r in critical)
        assert root.find("{http://www.w3.org/2000/svg}title") is not None


def test_write_plot(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    k = kernel("qv_apply")
    s = schedules("qv_apply")[-1]
    write_plot(s, k, tmp_path / "chart.svg")
    ET.parse(tmp_path / "chart.svg")
    with pytest.raises(PlotError, match=r"\.svg and \.png"):
        write_plot(s, k, tmp_path / "chart.pdf")
    if importlib.util.find_spec("matplotlib") is not None:
        write_plot(s, k, tmp_path / "chart.png")
        assert (tmp_path / "chart.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    monkeypatch.setattr(gantt, "_has_matplotlib", lambda: False)
    with pytest.raises(PlotError, match="matplotlib"):
        write_plot(s, k, tmp_path / "none.png")
    assert not (tmp_path / "none.png").exists()


@pytest.mark.parametrize("where", ["{tmp}/no/such/folder/chart.svg", "{tmp}"])
def test_a_plot_that_cannot_be_written_is_refused_before_any_work(
    tmp_path: Path, where: str
) -> None:  # fmt: skip
    """`schedule --plot` printed the listing and `drift --out` ran its study before
    finding that the chart could not be written; both now refuse at once."""
    path = where.format(tmp=tmp_path)
    for command in (["schedule", "qv_apply", "--procs", "3", "--plot", path],
                    ["drift", "--quick", "--out", path]):  # fmt: skip
        done = subprocess.run([sys.executable, "-m", "spatialgen.cli", *command],
                              capture_output=True, text=True, check=False)  # fmt: skip
        assert done.returncode == 2 and done.stdout == "", (command, done.stdout)
        assert done.stderr.count("\n") == 1 and f"cannot write a plot to {path}:" in done.stderr
