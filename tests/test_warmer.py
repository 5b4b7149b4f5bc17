"""The warmer: a second process that compiles a build's Numba forms into Numba's
cache while verification runs, and changes nothing else."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from test_build import write_spec

from spatialgen import pipeline, warmer
from spatialgen.emit import EmitContext, emit
from spatialgen.emit.base import Emitted
from spatialgen.spec import Operation, load_spec_file
from spatialgen.verify import verify


def _emitted(tmp_path: Path) -> tuple[Path, list[Emitted], dict[str, Operation]]:
    ops = load_spec_file(write_spec(tmp_path / "ops.py"))
    units = pipeline.schedule_kernels([pipeline.compile_operation(op) for op in ops],
                                      [pipeline.compile_operation(op, precision="float32").kernel
                                       for op in ops], None)  # fmt: skip
    emission = emit(units, EmitContext("spatialkernels", "paper"), ("numba",))
    folder = tmp_path / "build"
    for rel, text in emission.files.items():
        (folder / rel).parent.mkdir(parents=True, exist_ok=True)
        (folder / rel).write_text(text)
    return folder, emission.entries, {op.name: op for op in ops}


def _job(folder: Path, entries: list[Emitted], ops: dict[str, Operation]) -> str:
    return json.dumps({
        "folder": str(folder), "package": "spatialkernels", "parent": os.getpid(),
        "entries": [dataclasses.asdict(e) for e in entries],
        "ports": {n: [[(p.name, p.layout.size) for p in op.inputs],
                      [(p.name, p.layout.size) for p in op.outputs]] for n, op in ops.items()},
    }) + "\n"  # fmt: skip


def _warm(job: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "spatialgen.warmer"], input=job,
                          capture_output=True, text=True, timeout=600, check=False)  # fmt: skip


def _cached(folder: Path) -> set[str]:
    """The functions Numba's cache holds compiled code for (index files with data)."""
    cache = folder / "python" / "spatialkernels" / "__pycache__"
    return {p.name.split(".")[1].split("-")[0] for p in cache.glob("*.nbi")}


def test_the_warmer_fills_numba_cache_with_what_verification_loads(tmp_path: Path) -> None:
    folder, entries, ops = _emitted(tmp_path)
    done = _warm(_job(folder, entries, ops))
    assert done.returncode == 0, done.stderr
    cached = _cached(folder)
    # every Numba form of both kernels: scalar, scheduled, the gufunc loops, the soa loops
    for name in ("dot", "scale"):
        assert {name, f"__loop_{name}", f"__loop_{name}_f32", f"__soa_{name}",
                f"__soa_{name}_f32"} <= cached, cached  # fmt: skip
    # verification then loads them: it compiles nothing more (the index files stay)
    index = (folder / "python" / "spatialkernels" / "__pycache__").glob("*.nbi")
    before = {p: p.stat().st_mtime_ns for p in index}
    refs = pipeline.references_of(list(ops.values()))
    lines = verify(folder, entries, ops, refs, "spatialkernels", 50, 0)
    assert all("verified on 50" in line for line in lines)
    after = {p: p.stat().st_mtime_ns for p in before}
    assert after == before
    assert not list(folder.rglob("*.tmp.*")), "a half-written cache file"


def test_a_stopped_warmer_leaves_no_half_written_file(tmp_path: Path) -> None:
    folder, entries, ops = _emitted(tmp_path)
    proc = subprocess.Popen([sys.executable, "-m", "spatialgen.warmer"], stdin=subprocess.PIPE,
                            stdout=subprocess.DEVNULL, text=True)  # fmt: skip
    assert proc.stdin is not None
    proc.stdin.write(_job(folder, entries, ops))
    proc.stdin.close()
    deadline = time.monotonic() + 300
    while not _cached(folder) and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    proc.terminate()  # mid-way: the first form is cached, the others are not all
    assert proc.wait(timeout=60) == 0  # it exits as asked, not killed mid-statement
    assert not list(folder.rglob("*.tmp.*"))
    assert len(_cached(folder)) < 10


def test_a_stop_waits_for_a_cache_file_being_written() -> None:
    """SIGTERM while Numba's cache code runs (a file half-written, which Numba removes
    on an Exception but not on SystemExit) is deferred to the next form; elsewhere it
    exits at once. test_a_stopped_warmer_leaves_no_half_written_file meets that
    window only by chance."""
    stop = warmer._Stop()
    namespace: dict[str, object] = {"sys": sys, "stop": stop}
    exec(compile("def writing():\n    stop(15, sys._getframe())\n",
                 str(Path("site-packages", warmer._CACHE_WRITER)), "exec"), namespace)  # fmt: skip
    writing = namespace["writing"]
    assert callable(writing)
    writing()
    assert stop.asked
    with pytest.raises(SystemExit):
        warmer._Stop()(15, sys._getframe())


def test_nothing_is_started_on_one_core(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    folder, entries, ops = _emitted(tmp_path)
    monkeypatch.setattr(warmer, "_cores", lambda: 1)
    monkeypatch.setattr(subprocess, "Popen", lambda *a, **k: pytest.fail("a process was started"))
    with warmer.ahead(folder, "spatialkernels", entries, ops):
        pass


def test_an_orphaned_warmer_stops(tmp_path: Path) -> None:
    """Its parent gone (killed mid-build), the warmer stops at the next form."""
    folder, entries, ops = _emitted(tmp_path)
    job = json.loads(_job(folder, entries, ops))
    job["parent"] = -1  # not its parent: as if the parent had died
    done = _warm(json.dumps(job) + "\n")
    assert done.returncode == 0, done.stderr
    assert not _cached(folder)
