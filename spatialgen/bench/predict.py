"""Predicting a batch kernel's in-cache time per element from the program the
compiler emits, so that the report can say whether the HT/QV time ratio follows
from the machine code (the operation counts alone do not predict it).

    predict(ops, n, source_dir) -> Predictions
        .kernels[name]: KernelPrediction(loops, mca, ports)  cycles per element
        .note: how it was made (the CPU model, or why llvm-mca is absent), .seconds

The generated batch C is compiled as the benchmark compiles it (its compiler,
:data:`spatialgen.cbatch.FLAGS`) but to assembly (``-S``). The loops are read
off the assembly generically, whatever shape the emitter gives them (one loop,
a vectorized loop and its remainder, blocks of elements and their inner loops,
helpers the kernel calls): a loop is a conditional backward branch to a label
of the same function, its body the instructions from the label to the branch,
less those of the loops nested in it. Which loops a call runs, and how often,
is not guessed from the code: a copy of the assembly with a counter at every
loop header is linked and called once on ``n`` elements, with the operands the
benchmark uses. The prediction is then

    cycles per element = sum over loops of (iterations / n) * (cycles per iteration)

where a loop's cycles per iteration come from one of two models of the core:

* ``mca``: ``llvm-mca -mcpu=native`` on the body (total cycles / iterations of
  its simulation, so that dependency chains carried between iterations count);
* ``ports``: a bottleneck count, :class:`PortModel` of the host's core
  (:func:`host_port_model`): the body's uops by port class over the ports that
  take them (multiplies, FP arithmetic, shuffles, loads, stores, the issue
  width), divisions and square roots by their reciprocal throughput; the
  largest is the figure. llvm-mca's ``native`` is the CPU's model number, which
  a virtual machine may misreport (this bench's reports Rocket Lake on a core
  with AMX), and LLVM 14 has no scheduling model newer than Ice Lake; the port
  model is chosen by the CPU's features instead.

What is outside every loop (the dispatch on strides, a prologue, an epilogue of
straight-line code) is left out: it is paid once per call, amortized at the
benchmark's N. Both models take every load to hit L1, so the figure is for the
in-cache column at best (at N = 1000 the operands, 100-216 KB, sit in L2).
"""

from __future__ import annotations

import ctypes
import json
import math
import re
import shutil
import subprocess
import tempfile
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from spatialgen import cbatch, toolchain
from spatialgen.errors import UserError
from spatialgen.samples import sample_inputs
from spatialgen.spec import Operation

# llvm-mca simulates this many iterations of a body: enough that the pipeline's
# fill is a small part of the total, few enough to take well under a second.
MCA_ITERATIONS = 200
# The symbol of the counters the instrumented assembly increments, one per loop.
COUNTERS = "sg_loop_counts"

_LABEL = re.compile(r"^(\.?[A-Za-z_$][\w.$]*):")
_BRANCH = re.compile(r"^\t(j[a-z]+)\t(\.L\w+)\s*$")
_FUNCTION = re.compile(r"^\t\.type\t([\w.$]+),\s*@function")


@dataclass(frozen=True)
class Loop:
    """One loop of a function's assembly: its header label, and its own instructions
    from the header to the backward branch (those of the loops nested in it excluded)."""

    function: str
    header: str
    body: tuple[str, ...]


@dataclass(frozen=True)
class PortModel:
    """The throughput of a core, per cycle: multiplies and FMAs on ``mul_ports``, any
    FP arithmetic on ``fp_ports``, shuffles on ``shuffle_ports``, every vector uop on
    ``vector_ports``, ``loads`` and ``stores``, ``issue`` uops; a division or a square
    root holds its unit for its reciprocal throughput (cycles) at each vector width.
    Figures from Intel's optimization manual and uops.info."""

    name: str
    mul_ports: float
    fp_ports: float
    shuffle_ports: float
    vector_ports: float
    loads: float
    stores: float
    issue: float
    divide: tuple[tuple[int, float], ...]
    sqrt: tuple[tuple[int, float], ...]

    def text(self) -> str:
        return (f"{self.name}: {self.mul_ports:g} ports multiply, {self.fp_ports:g} add, "
                f"{self.shuffle_ports:g} shuffles, {self.loads:g} loads and {self.stores:g} "
                f"stores per cycle, {self.issue:g}-wide issue")  # fmt: skip


# Skylake-SP to Ice Lake (and Rocket Lake): FP arithmetic on ports 0 and 1 only.
ICE_LAKE = PortModel(
    "Ice Lake", mul_ports=2, fp_ports=2, shuffle_ports=1, vector_ports=3, loads=2, stores=1,
    issue=5, divide=((64, 4.0), (128, 4.0), (256, 8.0), (512, 16.0)),
    sqrt=((64, 4.5), (128, 4.5), (256, 9.0), (512, 18.0)),
)  # fmt: skip
# Golden Cove (Sapphire Rapids and later): a third adder on port 5, three loads, two stores.
GOLDEN_COVE = PortModel(
    "Golden Cove", mul_ports=2, fp_ports=3, shuffle_ports=1, vector_ports=3, loads=3, stores=2,
    issue=6, divide=((64, 4.0), (128, 4.0), (256, 8.0), (512, 16.0)),
    sqrt=((64, 4.5), (128, 4.5), (256, 9.0), (512, 18.0)),
)  # fmt: skip


def host_port_model(cpuinfo: Path = Path("/proc/cpuinfo")) -> PortModel:
    """The port model of the machine at hand: Golden Cove where the CPU has AVX512-FP16
    (Sapphire Rapids introduced it; a virtual machine may report an older model
    number, as this bench's does, so the features decide), else Ice Lake."""
    try:
        flags = next((line.split() for line in cpuinfo.read_text().splitlines()
                      if line.startswith("flags")), [])  # fmt: skip
    except OSError:
        flags = []
    return GOLDEN_COVE if "avx512_fp16" in flags else ICE_LAKE


@dataclass(frozen=True)
class Pressure:
    """The cycles per iteration of one body under :class:`PortModel`, and the
    resource that sets them."""

    cycles: float
    bound: str
    fp: float  # FP arithmetic instructions
    packed: float  # the share of them that is packed (vectorized)


@dataclass
class KernelPrediction:
    """Cycles per element of one kernel: each loop run with its iterations per
    element, and the two models' sums (nan where a model could not be run)."""

    kernel: str
    loops: list[tuple[Loop, float]]  # (loop, iterations per element)
    mca: float
    ports: float
    bound: str  # the port model's binding resource in the loop that costs most
    packed: float  # the share of packed FP arithmetic, weighted by iterations


@dataclass
class Predictions:
    """The predictions of one run: per kernel, how they were made, and what it cost."""

    n: int
    kernels: dict[str, KernelPrediction] = field(default_factory=dict)
    note: str = ""
    seconds: float = 0.0

    def ratio(self, model: str, a: str, b: str) -> float:
        """Kernel ``a``'s predicted cycles over ``b``'s, under ``model`` (mca or ports)."""
        pa, pb = self.kernels.get(a), self.kernels.get(b)
        if pa is None or pb is None:
            return math.nan
        x, y = getattr(pa, model), getattr(pb, model)
        return x / y if y > 0 else math.nan


class PredictionError(Exception):
    """The assembly could not be produced, instrumented or run; the message says why."""


def compile_assembly(source: Path, out: Path, include_dirs: Sequence[Path] = ()) -> str:
    """The assembly of the C file ``source``, compiled with the benchmark's compiler
    and flags (:data:`spatialgen.cbatch.FLAGS`, ``-S``), also written to ``out``."""
    cc = toolchain.find_compiler()
    includes = [arg for d in include_dirs for arg in ("-I", str(d))]
    cmd = [*cc, *cbatch.FLAGS, *includes, "-S", "-o", str(out), str(source)]
    done = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        first = (done.stderr.strip().splitlines() or ["no message"])[0]
        raise PredictionError(f"{source.name} did not compile to assembly: {first}")
    return out.read_text()


def functions(asm: str) -> dict[str, list[str]]:
    """The lines of every function of GCC's assembly, from its label to its ``.size``."""
    lines = asm.splitlines()
    names = {m.group(1) for line in lines if (m := _FUNCTION.match(line))}
    out: dict[str, list[str]] = {}
    current: list[str] | None = None
    for line in lines:
        label = _LABEL.match(line)
        if label and label.group(1) in names:
            current = out.setdefault(label.group(1), [])
        if current is not None:
            current.append(line)
            if line.startswith("\t.size\t"):
                current = None
    return out


def _instruction(line: str) -> bool:
    return line.startswith("\t") and not line.startswith("\t.") and bool(line.strip())


def find_loops(name: str, lines: Sequence[str]) -> list[Loop]:
    """The loops of one function (:func:`functions`): a conditional branch to a
    label above it opens one (several latches of one header make one loop); a
    range that holds a ``ret`` is not a loop, and of two ranges that overlap
    without nesting the outer is dropped. Innermost loops come first."""
    labels = {m.group(1): i for i, line in enumerate(lines) if (m := _LABEL.match(line))}
    spans: dict[str, tuple[int, int]] = {}
    for j, line in enumerate(lines):
        m = _BRANCH.match(line)
        if m is None or m.group(1) == "jmp" or labels.get(m.group(2), j) >= j:
            continue
        i = labels[m.group(2)]
        if any(lines[k].strip().startswith("ret") for k in range(i, j)):
            continue
        spans[m.group(2)] = (i, max(j, spans.get(m.group(2), (i, j))[1]))
    ranges = sorted(spans.items(), key=lambda kv: kv[1][1] - kv[1][0])
    kept: list[tuple[str, tuple[int, int]]] = []
    for header, (i, j) in ranges:
        crossing = any(i < a <= j < b or a < i <= b < j for _, (a, b) in kept)
        if not crossing:
            kept.append((header, (i, j)))
    loops = []
    for header, (i, j) in kept:
        inner = [(a, b) for h, (a, b) in kept if h != header and i <= a and b <= j]
        body = tuple(
            lines[k].strip()
            for k in range(i, j + 1)
            if _instruction(lines[k]) and not any(a <= k <= b for a, b in inner)
        )
        loops.append(Loop(name, header, body))
    return loops


def instrument(asm: str, loops: Sequence[Loop]) -> str:
    """``asm`` with a 64-bit counter per loop (``sg_loop_counts[k]`` for ``loops[k]``)
    incremented at its header. The increment keeps the flags (pushfq/popfq) and
    steps past the red zone below %rsp, which leaf functions use."""
    index = {(loop.function, loop.header): k for k, loop in enumerate(loops)}
    out: list[str] = []
    function = None
    for line in asm.splitlines():
        m = _LABEL.match(line)
        out.append(line)
        if m is None:
            continue
        if not m.group(1).startswith(".L"):
            function = m.group(1)
        k = index.get((function or "", m.group(1)))
        if k is not None:
            out += ["\tleaq\t-128(%rsp), %rsp", "\tpushfq",
                    f"\tincq\t.L{COUNTERS}+{8 * k}(%rip)", "\tpopfq",
                    "\tleaq\t128(%rsp), %rsp"]  # fmt: skip
    size = 8 * max(len(loops), 1)
    out += ["\t.bss", "\t.align 8", f"\t.globl\t{COUNTERS}", f"\t.type\t{COUNTERS}, @object",
            f"\t.size\t{COUNTERS}, {size}", f"{COUNTERS}:", f".L{COUNTERS}:",
            f"\t.zero\t{size}", '\t.section\t.note.GNU-stack,"",@progbits']  # fmt: skip
    return "\n".join(out) + "\n"


def _operands(text: str) -> list[str]:
    """The operands of an AT&T instruction, split at the commas outside parentheses
    (masks and broadcasts, ``{%k1}`` ``{1to4}``, removed)."""
    text = re.sub(r"\{[^}]*\}", "", text)
    parts, depth, word = [], 0, ""
    for ch in text:
        depth += (ch == "(") - (ch == ")")
        if ch == "," and depth == 0:
            parts.append(word.strip())
            word = ""
        else:
            word += ch
    if word.strip():
        parts.append(word.strip())
    return parts


def _memory(operand: str) -> bool:
    return "(" in operand or (not operand.startswith(("%", "$")) and bool(operand))


_FP_ARITH = re.compile(r"^v?(add|sub|mul|f[n]?m(add|sub)\w*|min|max|addsub|hadd|hsub|cvt\w*)"
                       r"(p[sd]|s[sd])$")  # fmt: skip
_SHUFFLE = re.compile(r"^v?(unpck[hl]p[sd]|shuf\w*|perm\w*|insert\w*|extract\w*|movddup|"
                      r"movhlps|movlhps|movs[hl]dup|broadcast\w*|pbroadcast\w*|pshuf\w*|palignr|"
                      r"punpck\w*|pack\w*|expand\w*|compress\w*|gather\w*)$")  # fmt: skip
_VECTOR = re.compile(r"^v?(and|andn|or|xor|blend\w*|p\w+|mov\w*p[sd]|movdq\w*)")


def _width(operands: Sequence[str], mnemonic: str) -> int:
    if mnemonic.endswith(("sd", "ss")) and not mnemonic.startswith(("vbroadcast", "vmovddup")):
        return 64
    text = " ".join(operands)
    return 512 if "%zmm" in text else 256 if "%ymm" in text else 128


def port_pressure(body: Iterable[str], model: PortModel) -> Pressure:
    """The cycles per iteration of ``body`` (AT&T instructions) under ``model``."""
    count = {"mul": 0.0, "add": 0.0, "shuffle": 0.0, "vector": 0.0, "load": 0.0,
             "store": 0.0, "uops": 0.0}  # fmt: skip
    unit = packed = 0.0
    for line in body:
        mnemonic, _, rest = line.partition("\t")
        mnemonic = mnemonic.strip()
        ops = _operands(rest)
        count["uops"] += 1
        if mnemonic.startswith(("lea", "nop")):
            continue
        if ops and _memory(ops[-1]) and not mnemonic.startswith(("cmp", "test", "prefetch")):
            count["store"] += 1
            count["uops"] += 1  # store address and store data
        if any(_memory(o) for o in ops[:-1]) or (
            len(ops) == 1 and _memory(ops[0]) and not mnemonic.startswith("j")
        ):
            count["load"] += 1
        name = mnemonic[:-1] if mnemonic.endswith(("x", "y", "z")) else mnemonic
        width = _width(ops, name)
        if re.match(r"^v?div(p[sd]|s[sd])$", name):
            unit += dict(model.divide)[width]
            count["mul"] += 1
        elif re.match(r"^v?sqrt(p[sd]|s[sd])$", name):
            unit += dict(model.sqrt)[width]
            count["mul"] += 1
        elif _FP_ARITH.match(name):
            count["mul" if re.match(r"^v?(mul|f)", name) else "add"] += 1
            packed += width > 64
        elif _SHUFFLE.match(name) and not (ops and _memory(ops[0]) and "broadcast" in name):
            count["shuffle"] += 1
        elif _VECTOR.match(name) and not ("mov" in name and any(_memory(o) for o in ops)):
            count["vector"] += 1  # a move to or from memory is a load or a store alone
    fp = count["mul"] + count["add"]
    cycles = {
        "multiply ports": count["mul"] / model.mul_ports,
        "FP ports": fp / model.fp_ports,
        "shuffle port": count["shuffle"] / model.shuffle_ports,
        "vector ports": (fp + count["shuffle"] + count["vector"]) / model.vector_ports,
        "loads": count["load"] / model.loads,
        "stores": count["store"] / model.stores,
        "issue": count["uops"] / model.issue,
        "divider": unit,
    }
    bound = max(cycles, key=lambda k: cycles[k])
    return Pressure(cycles[bound], bound, fp, packed / fp if fp else 0.0)


def llvm_mca() -> str | None:
    """The llvm-mca executable on the PATH (or a versioned one, llvm-mca-14), or None."""
    found = shutil.which("llvm-mca")
    if found:
        return found
    for version in range(20, 10, -1):
        found = shutil.which(f"llvm-mca-{version}")
        if found:
            return found
    return None


def mca_cycles(body: Sequence[str], mca: str) -> tuple[float, str]:
    """llvm-mca's cycles per iteration of ``body`` on the host's CPU (its total
    cycles over its iterations), and the CPU model's name."""
    text = "\n".join(line for line in body if not line.startswith("nop")) + "\n"
    cmd = [mca, "-mcpu=native", "-json", f"-iterations={MCA_ITERATIONS}"]
    done = subprocess.run(cmd, input=text, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        first = (done.stderr.strip().splitlines() or ["no message"])[0]
        raise PredictionError(f"llvm-mca failed: {first}")
    return parse_mca(done.stdout)


def parse_mca(output: str) -> tuple[float, str]:
    """Cycles per iteration and the CPU's name from llvm-mca's ``-json`` output."""
    try:
        data = json.loads(output)
        summary = data["CodeRegions"][0]["SummaryView"]
        cycles = summary["TotalCycles"] / summary["Iterations"]
    except (ValueError, KeyError, IndexError, TypeError, ZeroDivisionError) as exc:
        raise PredictionError(f"llvm-mca's output was not understood ({exc!r})") from exc
    return float(cycles), str(data.get("TargetInfo", {}).get("CPUName", "?"))


def batch_arguments(op: Operation, n: int) -> tuple[list[int], list[np.ndarray]]:
    """The arguments of ``<op>_batch`` on ``n`` elements as the benchmark calls it
    (each operand contiguous, its stride its row length), and the arrays behind them."""
    inputs = sample_inputs(op, n)
    arrays = [inputs[p.name] for p in op.inputs]
    arrays += [np.empty((n, p.layout.size)) for p in op.outputs]
    args = [n]
    for a in arrays:
        args += [a.ctypes.data, a.shape[1]]
    return args, arrays


def count_iterations(lib: ctypes.CDLL, nloops: int, symbol: str, args: Sequence[int]) -> list[int]:
    """How often each loop's header is reached in one call of ``symbol(*args)`` in an
    instrumented library (:func:`instrument`), ``symbol`` taking a batch signature:
    ``n``, then a pointer (an int here) and a stride per operand."""
    counts = (ctypes.c_uint64 * max(nloops, 1)).in_dll(lib, COUNTERS)
    fn = getattr(lib, symbol)
    fn.restype = None
    fn.argtypes = [ctypes.c_ssize_t if k % 2 == 0 else ctypes.c_void_p for k in range(len(args))]
    ctypes.memset(counts, 0, ctypes.sizeof(counts))
    fn(*args)
    return list(counts)[:nloops]


def _kernel(
    name: str, ran: list[tuple[Loop, float]], model: PortModel,
    mca_cycles_of: dict[Loop, tuple[float, str]],
) -> KernelPrediction:  # fmt: skip
    """One kernel's prediction from the loops it ran (with their iterations per
    element); llvm-mca's figure is nan unless every loop has one."""
    pressures = [(port_pressure(loop.body, model), per) for loop, per in ran]
    worst = max(pressures, key=lambda x: x[0].cycles * x[1], default=None)
    fp = sum(p.fp * per for p, per in pressures)
    packed = sum(p.packed * p.fp * per for p, per in pressures) / fp if fp else 0.0
    mca = math.nan
    if all(loop in mca_cycles_of for loop, _ in ran):
        mca = sum(mca_cycles_of[loop][0] * per for loop, per in ran)
    return KernelPrediction(
        name, ran, mca, sum(p.cycles * per for p, per in pressures),
        worst[0].bound if worst else "-", packed,
    )  # fmt: skip


def predict(ops: Sequence[Operation], n: int, source_dir: Path | None = None,
            package: str = cbatch.PACKAGE) -> Predictions:  # fmt: skip
    """The predicted cycles per element of each ``<package>_<kernel>_batch`` of
    ``ops`` on ``n`` elements, from the C of ``source_dir`` (default: the catalogue's;
    see the module doc); ``mca`` is nan for all where llvm-mca is absent, the note
    saying so.

    Raises:
        PredictionError: the assembly did not compile, assemble or run.
        UserError: no C compiler, or the generated C is missing.
    """
    t0 = time.perf_counter()
    folder = cbatch.generated_c_dir(package) if source_dir is None else source_dir
    mca, model = llvm_mca(), host_port_model()
    with tempfile.TemporaryDirectory(prefix="spatialgen-predict-") as tmp:
        work = Path(tmp)
        asm = compile_assembly(folder / f"{package}_batch.c", work / "batch.s", [folder])
        loops = [loop for name, lines in functions(asm).items() for loop in find_loops(name, lines)]
        (work / "instrumented.s").write_text(instrument(asm, loops))
        try:
            library = toolchain.compile_shared(
                [work / "instrumented.s", folder / f"{package}.c"], work, "counted",
                cbatch.FLAGS, include_dirs=[folder],
            )  # fmt: skip
        except UserError as exc:
            raise PredictionError(f"the instrumented assembly did not build: {exc}") from exc
        # A loaded library stays mapped once its file is gone.
        lib = ctypes.CDLL(str(library))
        result = Predictions(n)
        mca_cycles_of: dict[Loop, tuple[float, str]] = {}
        for op in ops:
            args, _arrays = batch_arguments(op, n)
            counts = count_iterations(lib, len(loops), f"{package}_{op.name}_batch", args)
            ran = [(loop, c / n) for loop, c in zip(loops, counts, strict=True) if c]
            if mca is not None:
                for loop, _ in ran:
                    if loop not in mca_cycles_of:
                        mca_cycles_of[loop] = mca_cycles(loop.body, mca)
            result.kernels[op.name] = _kernel(op.name, ran, model, mca_cycles_of)
    cpus = sorted({cpu for _, cpu in mca_cycles_of.values()}) or ["?"]
    where = (f"llvm-mca -mcpu=native ({', '.join(cpus)})" if mca else
             "llvm-mca not found (install llvm), so its column is `-`")  # fmt: skip
    result.note = f"{where}; port model {model.text()}"
    result.seconds = time.perf_counter() - t0
    return result
