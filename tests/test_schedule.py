"""Parallel schedules, their simulation, latency profiles and tree-height reduction."""

from __future__ import annotations

import dataclasses
import json
import math
import subprocess
import sys
import time
import tracemalloc
from collections.abc import Callable
from functools import cache
from pathlib import Path

import numpy as np
import pytest

from spatialgen.catalogue import CATALOGUE
from spatialgen.cost import PAPER
from spatialgen.errors import UserError
from spatialgen.ir import Input, Instr, Kernel, Op, Temp, verify
from spatialgen.lower import lower
from spatialgen.machine import CLASSES, MAX_LATENCY, OP_CLASS, ProfileError
from spatialgen.optimize import optimize
from spatialgen.puma import puma_operations
from spatialgen.reassociate import reassociate
from spatialgen.schedule import (
    MODERN,
    PAPER_MACHINE,
    PROFILES,
    LatencyProfile,
    Schedule,
    ScheduleError,
    Slot,
    dag,
    doublings,
    doublings_as_operations,
    exact,
    list_schedule,
    load_profile,
    min_processors,
    optimal_schedule,
    simulate,
    validate,
)
from spatialgen.spec import Port, Vec

NAMES = sorted(CATALOGUE)


@cache
def kernel(name: str, reassociated: bool = False) -> Kernel:
    k = optimize(lower(CATALOGUE[name]))
    return reassociate(k) if reassociated else k


# ---- numpy references, written from the mathematics ------------------------------------


def rotation(q: np.ndarray) -> np.ndarray:
    """The rotation matrix of the unit quaternion q = [s, x, y, z]."""
    s, x, y, z = q
    return np.array(
        [
            [s * s + x * x - y * y - z * z, 2 * (x * y - s * z), 2 * (x * z + s * y)],
            [2 * (x * y + s * z), s * s - x * x + y * y - z * z, 2 * (y * z - s * x)],
            [2 * (x * z - s * y), 2 * (y * z + s * x), s * s - x * x - y * y + z * z],
        ]
    )


def hamilton(q: np.ndarray, r: np.ndarray) -> np.ndarray:
    s, x, y, z = q
    left = np.array([[s, -x, -y, -z], [x, s, -z, y], [y, z, s, -x], [z, -y, x, s]])
    return left @ r


def homogeneous(t: np.ndarray) -> np.ndarray:
    o, a, p = t[0:3], t[3:6], t[6:9]
    h = np.eye(4)
    h[:3, 0], h[:3, 1], h[:3, 2], h[:3, 3] = np.cross(o, a), o, a, p
    return h


def stored(h: np.ndarray) -> np.ndarray:
    return np.concatenate([h[:3, 1], h[:3, 2], h[:3, 3]])


def five_steps(t: np.ndarray) -> np.ndarray:
    o, a, p = t[0:3], t[3:6], t[6:9]
    n = np.cross(o, a)
    a2 = a + np.cross(n, o)
    o1 = np.cross(a2, n)
    return np.concatenate([o1 / np.linalg.norm(o1), a2 / np.linalg.norm(a2), p])


def unit_quat(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    return q / np.linalg.norm(q)


def rigid_ht(rng: np.random.Generator) -> np.ndarray:
    r = rotation(unit_quat(rng))
    return np.concatenate([r[:, 1], r[:, 2], rng.normal(size=3)])


def rigid_qv(rng: np.random.Generator) -> np.ndarray:
    return np.concatenate([unit_quat(rng), rng.normal(size=3)])


def perturbed(x: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    return x + 0.05 * rng.normal(size=x.shape)


Case = tuple[dict[str, Callable[[np.random.Generator], np.ndarray]], Callable[..., np.ndarray]]
REFERENCES: dict[str, Case] = {
    "ht_apply": (
        {"T": lambda g: perturbed(rigid_ht(g), g), "v": lambda g: g.normal(size=3)},
        lambda T, v: (homogeneous(T) @ np.append(v, 1.0))[:3],
    ),
    "ht_compose": (
        {"T": rigid_ht, "U": rigid_ht},
        lambda T, U: stored(homogeneous(T) @ homogeneous(U)),
    ),
    "ht_inverse": ({"T": rigid_ht}, lambda T: stored(np.linalg.inv(homogeneous(T)))),
    "ht_normalize": ({"T": lambda g: perturbed(rigid_ht(g), g)}, lambda T: five_steps(T)),
    "ht_apply_normalized": (
        {"T": lambda g: perturbed(rigid_ht(g), g), "v": lambda g: g.normal(size=3)},
        lambda T, v: (homogeneous(five_steps(T)) @ np.append(v, 1.0))[:3],
    ),
    "quat_mul": ({"q": unit_quat, "r": lambda g: g.normal(size=4)}, hamilton),
    "quat_normalize": ({"q": lambda g: g.normal(size=4)}, lambda q: q / np.linalg.norm(q)),
    "qv_apply": (
        {"T": rigid_qv, "v": lambda g: g.normal(size=3)},
        lambda T, v: rotation(T[:4]) @ v + T[4:],
    ),
    "qv_compose": (
        {"A": rigid_qv, "B": rigid_qv},
        lambda A, B: np.concatenate([hamilton(A[:4], B[:4]), rotation(A[:4]) @ B[4:] + A[4:]]),
    ),
    "qv_inverse": (
        {"A": rigid_qv},
        lambda A: np.concatenate([A[:4] * [1, -1, -1, -1], -rotation(A[:4]).T @ A[4:]]),
    ),
    "qv_apply_normalized": (
        {"T": lambda g: perturbed(rigid_qv(g), g), "v": lambda g: g.normal(size=3)},
        lambda T, v: rotation(T[:4] / np.linalg.norm(T[:4])) @ v + T[4:],
    ),
}


def random_inputs(name: str, n: int, seed: int) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """n random cases as (size, n) arrays, and the reference outputs (size, n)."""
    makers, ref = REFERENCES[name]
    rng = np.random.default_rng(seed)
    cases = [{port: make(rng) for port, make in makers.items()} for _ in range(n)]
    inputs = {port: np.stack([c[port] for c in cases], axis=1) for port in makers}
    expected = np.stack([ref(**c) for c in cases], axis=1)
    return inputs, expected


# ---- schedules ---------------------------------------------------------------------------


@pytest.mark.parametrize("reassociated", [False, True])
@pytest.mark.parametrize("name", NAMES)
def test_list_schedules_valid_and_above_bounds(name: str, reassociated: bool) -> None:
    k = kernel(name, reassociated)
    for profile in (PAPER_MACHINE, MODERN):
        d = dag(k, profile)
        for p in range(1, 31):
            s = list_schedule(k, p, profile)
            validate(s)
            assert s.cycles >= d.lower_bound(p) >= d.critical_path
            assert max((sl.processor for sl in s.slots), default=0) <= p
        assert list_schedule(k, max(d.width, 1), profile).cycles == d.critical_path


@pytest.mark.parametrize("name", NAMES)
def test_exact_optimum_between_bound_and_list(name: str) -> None:
    k = kernel(name, True)
    d = dag(k)
    for p in range(1, 31):
        opt = optimal_schedule(k, p, budget=2000)
        validate(opt.schedule)
        assert d.lower_bound(p) <= opt.lower_bound <= opt.schedule.cycles
        assert opt.schedule.cycles <= list_schedule(k, p).cycles
        if opt.proved:
            assert opt.lower_bound == opt.schedule.cycles


def test_exact_beats_list_where_list_is_not_optimal() -> None:
    k = kernel("ht_normalize")
    assert list_schedule(k, 4).cycles == 14
    opt = optimal_schedule(k, 4)
    assert (opt.schedule.cycles, opt.proved, opt.schedule.proved) == (13, True, True)


@pytest.mark.parametrize("name", NAMES)
def test_min_processors_reaches_critical_path(name: str) -> None:
    k = kernel(name, True)
    m = min_processors(k)
    validate(m.schedule)
    assert m.schedule.cycles == dag(k).critical_path
    assert m.schedule.P == m.P
    if m.proved and m.P > 1:
        fewer = optimal_schedule(k, m.P - 1, budget=20_000)
        assert not fewer.proved or fewer.schedule.cycles > m.schedule.cycles


@pytest.mark.parametrize(
    ("name", "procs", "cycles"),
    [("quat_mul", 16, 3), ("quat_normalize", 4, 5), ("ht_normalize", 6, 12), ("ht_apply", 9, 4)],
)
def test_paper_parallel_figures(name: str, procs: int, cycles: int) -> None:
    """Procedure 4, Sec. 4.3.4 (both normalizations) and Procedure 1, reproduced."""
    m = min_processors(kernel(name, True))
    assert (m.P, m.schedule.cycles, m.proved) == (procs, cycles, True)


def test_listing_and_json() -> None:
    k = kernel("qv_apply")
    s = list_schedule(k, 9)
    text = s.listing()
    assert text.splitlines()[0].startswith("qv_apply: 9 processors, 6 cycles")
    assert "  1. [9]" in text and "2.0*t" in text  # a free doubling folded into its reader
    assert text.splitlines()[-1].startswith("  out = [t")
    data = json.loads(s.to_json())
    assert data["processors"] == 9 and data["cycles"] == 6
    assert data["proved"] is (dag(k).critical_path == 6) is True
    assert data["inputs"] == {"T": 7, "v": 3}
    assert len(data["slots"]) == dag(k).work and len(data["outputs"]["out"]) == 3
    assert {"instruction", "cycle", "processor", "operands"} <= set(data["slots"][0])


# ---- simulation ----------------------------------------------------------------------------


@pytest.mark.parametrize("name", sorted(REFERENCES))
def test_simulation_matches_numpy_reference(name: str) -> None:
    inputs, expected = random_inputs(name, 40, seed=len(name))
    for reassociated in (False, True):
        k = kernel(name, reassociated)
        for profile in (PAPER_MACHINE, MODERN):
            for p in (1, 3, 9, 30):
                out = simulate(list_schedule(k, p, profile), inputs)["out"]
                np.testing.assert_allclose(out, expected, rtol=1e-12, atol=1e-12)
        out = simulate(min_processors(k).schedule, inputs)["out"]
        np.testing.assert_allclose(out, expected, rtol=1e-12, atol=1e-12)


def test_simulation_of_branching_conversion() -> None:
    """qv_from_ht (comparisons and selections): the quaternion gives back the rotation."""
    rng = np.random.default_rng(7)
    ts = [rigid_ht(rng) for _ in range(30)]
    k = kernel("qv_from_ht")
    out = simulate(list_schedule(k, 5), {"T": np.stack(ts, axis=1)})["out"]
    for t, qv in zip(ts, out.T, strict=True):
        np.testing.assert_allclose(rotation(qv[:4]), homogeneous(t)[:3, :3], atol=1e-12)
        np.testing.assert_allclose(qv[4:], t[6:], atol=0)


def _broken(s: Schedule, slot: int, **change: int) -> Schedule:
    slots = list(s.slots)
    slots[slot] = dataclasses.replace(slots[slot], **change)
    return dataclasses.replace(s, slots=tuple(slots))


def test_broken_schedules_refused() -> None:
    k = kernel("qv_apply")
    inputs, _ = random_inputs("qv_apply", 3, seed=0)
    good = list_schedule(k, 9)
    i = next(n for n, s in enumerate(good.slots) if s.cycle == 2)  # reads a cycle-1 product
    early = _broken(good, i, cycle=1, processor=10)
    early = dataclasses.replace(early, P=10)
    taken = _broken(good, i, processor=good.slots[i + 1].processor)  # also in cycle 2
    slower = dataclasses.replace(good, profile=MODERN)  # 1-cycle spacing, 4-cycle latency
    dropped = dataclasses.replace(good, slots=good.slots[1:])
    outside = _broken(good, i, processor=good.P + 1)
    for bad, why in [
        (early, "not ready"),
        (taken, "already issued|issues twice"),
        (slower, "not ready"),
        (dropped, "never computed|not scheduled"),
        (outside, "only processors|outside"),
    ]:
        with pytest.raises(ScheduleError, match=why):
            simulate(bad, inputs)
        with pytest.raises(ScheduleError):
            validate(bad)


def test_hand_written_schedule_runs() -> None:
    x = Input("x", 0)
    body = (Instr(Temp(0), Op.MUL, (x, x)), Instr(Temp(1), Op.SCALE, (Temp(0), -1.0)))
    port = Port("x", Vec(1))
    k = Kernel("neg_square", (port,), (Port("out", Vec(1)),), body, (("out", 0, Temp(1)),))
    verify(k)
    s = Schedule(k, PAPER_MACHINE, 1, 1, (Slot(body[0], 1, 1),))
    validate(s)
    assert (s.kernel_name, s.free, s.proved) == ("neg_square", (body[1],), False)
    assert simulate(s, {"x": np.array([3.0])})["out"][0] == -9.0
    with pytest.raises(ScheduleError, match="never computed"):
        simulate(dataclasses.replace(s, cycles=0, slots=()), {"x": np.array([3.0])})
    with pytest.raises(ScheduleError, match="not ready before cycle 5"):  # a 4-cycle multiply
        simulate(dataclasses.replace(s, profile=MODERN), {"x": np.array([3.0])})
    with pytest.raises(ScheduleError, match="a schedule of neg_square given for other"):
        validate(s, dataclasses.replace(k, name="other"))


# ---- reassociation -------------------------------------------------------------------------


@pytest.mark.parametrize("name", NAMES)
def test_reassociation_keeps_counts_and_never_deepens(name: str) -> None:
    k = kernel(name)
    for profile in (PAPER_MACHINE, MODERN):
        r = reassociate(k, profile)
        verify(r)
        assert PAPER.count(r) == PAPER.count(k)
        assert dag(r, profile).critical_path <= dag(k, profile).critical_path


def _chain_kernel(n: int) -> Kernel:
    """x0 - x1 + x2 - x3 + ... as a left-leaning chain, with one product inside."""
    xs = [Input("x", i) for i in range(n)]
    body = [Instr(Temp(0), Op.MUL, (xs[0], xs[1]))]
    acc: Temp = Temp(0)
    for i, x in enumerate(xs[2:]):
        dest = Temp(len(body))
        body.append(Instr(dest, Op.SUB if i % 2 else Op.ADD, (acc, x)))
        acc = dest
    port = Port("x", Vec(n))
    return Kernel(f"chain{n}", (port,), (Port("out", Vec(1)),), tuple(body), (("out", 0, acc),))


def test_reassociation_shortens_a_long_sum_exactly() -> None:
    k = _chain_kernel(18)
    r = reassociate(k)
    assert dag(k).critical_path == 17  # one multiply, then 16 additions in a row
    assert dag(r).critical_path == 5  # ceil(log2 18): the product is its pair's first level
    assert PAPER.count(r) == PAPER.count(k)
    x = np.random.default_rng(3).normal(size=(18, 10))
    expected = x[0] * x[1] + sum(x[i] * (1 if i % 2 == 0 else -1) for i in range(2, 18))
    for kk in (k, r):
        out = simulate(list_schedule(kk, 4), {"x": x})["out"][0]
        np.testing.assert_allclose(out, expected, rtol=1e-13, atol=1e-13)


# ---- latency profiles ----------------------------------------------------------------------


GOOD = 'name = "dsp"\n[latency]\nadd = 3\nmul = 3\ndiv = 12\nsqrt = 12\ntrig = 30\ncmp = 1\n'


def test_profiles() -> None:
    assert set(PROFILES) == {"paper", "modern"}
    assert set(PAPER_MACHINE.latency.values()) == {1}
    assert MODERN.of(Op.DIV) > MODERN.of(Op.MUL)


def test_load_profile(tmp_path: Path) -> None:
    path = tmp_path / "dsp.toml"
    path.write_text(GOOD)
    prof = load_profile(path)
    assert prof.name == "dsp" and prof.of(Op.SUB) == 3 and prof.of(Op.SELECT) == 1
    assert (
        list_schedule(kernel("qv_apply"), 9, prof).cycles
        == dag(kernel("qv_apply"), prof).critical_path
    )


RULE = f"must be a whole number of cycles from 1 to {MAX_LATENCY}"


@pytest.mark.parametrize(
    ("text", "why"),
    [
        (GOOD.replace("cmp = 1", "cmp = 1\nfma = 4"), "unknown operation class fma"),
        (GOOD.replace("mul = 3", "mul = 0"), f"latency of mul {RULE}, not 0"),
        (GOOD.replace("mul = 3", "mul = -2"), f"latency of mul {RULE}, not -2"),
        (GOOD.replace("mul = 3", "mul = 2.5"), f"latency of mul {RULE}, not 2.5"),
        (GOOD.replace("mul = 3", "mul = 3.0"), f"latency of mul {RULE}, not 3.0"),
        (GOOD.replace("mul = 3", "mul = true"), f"latency of mul {RULE}, not True"),
        (GOOD.replace("mul = 3", 'mul = "3"'), f"latency of mul {RULE}, not '3'"),
        (GOOD.replace("mul = 3", "mul = nan"), f"latency of mul {RULE}, not nan"),
        (GOOD.replace("mul = 3", "mul = inf"), f"latency of mul {RULE}, not inf"),
        (GOOD.replace("trig = 30", "trig = 10001"), f"latency of trig {RULE}, not 10001"),
        (GOOD.replace("trig = 30\n", ""), "no latency for trig"),
        (GOOD.replace("[latency]", "[latencies]"), "needs a \\[latency\\] table"),
        (GOOD.replace("add = 3", "add = "), "not a TOML file"),
        (GOOD + "speed = 3\n", "unknown operation class speed"),  # below [latency]: in it
        ("speed = 3\n" + GOOD, "unknown key speed"),
    ],
)
def test_bad_profiles_rejected(tmp_path: Path, text: str, why: str) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ProfileError, match=why) as caught:
        load_profile(path)
    assert isinstance(caught.value, UserError) and isinstance(caught.value, ValueError)
    message = str(caught.value)
    assert message.startswith(f"{path}: ") and "\n" not in message  # one line, naming the file


def test_latency_bounds_are_inclusive_and_checked_in_code_too(tmp_path: Path) -> None:
    path = tmp_path / "slow.toml"
    path.write_text(GOOD.replace("trig = 30", f"trig = {MAX_LATENCY}"))
    assert load_profile(path).latency["trig"] == MAX_LATENCY
    for bad in (0, -1, MAX_LATENCY + 1, 2.0, math.nan, True):
        with pytest.raises(ProfileError, match=f"latency of div {RULE}"):
            LatencyProfile("x", {**PAPER_MACHINE.latency, "div": bad})  # type: ignore[dict-item]
    with pytest.raises(ProfileError, match="no latency for cmp"):
        LatencyProfile("x", {c: 1 for c in CLASSES if c != "cmp"})


# ---- the search budget, and bounded memory whatever the latencies --------------------------


def test_budget_counts_steps_not_seconds() -> None:
    """The same budget gives the same schedule, however fast the machine."""
    k = kernel("ht_normalize")
    assert list_schedule(k, 4).cycles == 14
    for budget in (0, 1, 3):  # 16 steps prove 13 cycles
        opt = optimal_schedule(k, 4, budget=budget)
        assert opt.steps <= budget and not opt.proved and opt.schedule.cycles == 14
        assert dag(k).lower_bound(4) == 12 <= opt.lower_bound <= 13
        assert not json.loads(opt.schedule.to_json())["proved"]
    runs = [optimal_schedule(k, 3, budget=1000) for _ in range(2)]
    assert runs[0] == runs[1] and runs[0].steps == 1000 and not runs[0].proved
    validate(runs[0].schedule)
    assert optimal_schedule(k, 3).schedule.cycles == 17 and optimal_schedule(k, 3).proved
    assert not hasattr(runs[0], "seconds")


def test_min_processors_within_budget() -> None:
    k = kernel("ht_normalize", True)
    assert min_processors(k).P == 6
    starved = min_processors(k, budget=0)  # no search: only list schedules can settle a P
    assert starved.steps == 0 and not starved.proved and starved.P >= 6
    assert starved.schedule.cycles == dag(k).critical_path and starved.schedule.proved


def test_a_small_memo_loses_no_answer(monkeypatch: pytest.MonkeyPatch) -> None:
    """The memo of failed states only prunes: evicting from it costs steps, never
    a wrong answer."""
    k = kernel("ht_normalize")
    want = optimal_schedule(k, 3)
    assert (want.schedule.cycles, want.proved) == (17, True) and want.steps > 1024
    monkeypatch.setattr(exact, "MEMO_ENTRIES", 1024)
    assert optimal_schedule(k, 3) == want
    monkeypatch.setattr(exact, "MEMO_ENTRIES", 64)
    starved = optimal_schedule(k, 3, budget=20_000)
    assert (starved.steps, starved.proved) == (20_000, False)
    assert starved.schedule.cycles >= 17 and starved.lower_bound <= 17
    validate(starved.schedule)


def _trig_profile(trig: int) -> LatencyProfile:
    return LatencyProfile(f"trig{trig}", {**MODERN.latency, "trig": trig})


PUMA_IK = next(op for op in puma_operations() if op.name == "puma_ik")


@pytest.mark.parametrize("trig", [200, 1000, 10_000])
def test_long_latencies_take_little_time_and_memory(trig: int) -> None:
    """Memory does not grow with the latencies (it was a horizon x horizon table)."""
    k = reassociate(optimize(lower(PUMA_IK)))
    profile = _trig_profile(trig)
    tracemalloc.start()
    start = time.monotonic()
    try:
        opt = optimal_schedule(k, 2, profile)
        mp = min_processors(k, profile)
        listing = opt.schedule.listing()
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert time.monotonic() - start < 10 and peak < 50e6
    validate(opt.schedule)
    validate(mp.schedule)
    assert opt.proved and opt.schedule.cycles >= dag(k, profile).critical_path > 2 * trig
    assert len(listing.splitlines()) < 3 * dag(k).work  # a run of idle cycles is one line
    assert "(waiting)" in listing


def _schedule_puma_ik(profile: Path) -> subprocess.CompletedProcess[str]:
    """``spatialgen schedule puma_ik --procs 2`` under the latency profile file ``profile``."""
    return subprocess.run(
        [sys.executable, "-m", "spatialgen.cli", "schedule", "puma_ik", "--procs", "2",
         "--profile", str(profile)],
        capture_output=True, text=True, timeout=60, check=False,
    )  # fmt: skip


@pytest.mark.parametrize("trig", [200, 1000, 10_000])
def test_cli_schedules_with_long_latencies(tmp_path: Path, trig: int) -> None:
    path = tmp_path / f"trig{trig}.toml"
    path.write_text(GOOD.replace("trig = 30", f"trig = {trig}"))
    done = _schedule_puma_ik(path)
    assert done.returncode == 0, done.stderr
    assert "proved optimal" in done.stdout.splitlines()[-1]


def test_cli_refuses_a_latency_above_the_maximum(tmp_path: Path) -> None:
    path = tmp_path / "slow.toml"
    path.write_text(GOOD.replace("trig = 30", f"trig = {MAX_LATENCY + 1}"))
    done = _schedule_puma_ik(path)
    assert done.returncode == 2
    assert f"{path}: latency of trig {RULE}" in done.stderr


# ---- artefacts that say what is true -------------------------------------------------------


_JSON_OPS: dict[str, Callable[..., np.ndarray]] = {
    "add": np.add, "sub": np.subtract, "mul": np.multiply, "div": np.divide, "sqrt": np.sqrt,
    "sin": np.sin, "cos": np.cos, "atan2": np.arctan2, "max": np.maximum, "min": np.minimum,
    "abs": np.abs, "copysign": np.copysign,
    "gt": lambda a, b: (a > b) * 1.0, "ge": lambda a, b: (a >= b) * 1.0,
    "and": lambda a, b: ((a != 0) & (b != 0)) * 1.0,
    "select": lambda c, a, b: np.where(c != 0, a, b),
}  # fmt: skip
CLASS_OF = {op.value: c for op, c in OP_CLASS.items()}


def run_json(text: str, inputs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Execute a schedule from its JSON alone (inputs: one array per port), checking
    the processors and that every value is read once it is ready."""
    data = json.loads(text)
    assert {p: len(x) for p, x in inputs.items()} == data["inputs"]
    values: dict[str, tuple[np.ndarray, int]] = {}  # t<id> -> (value, cycle it is ready)

    def operand(a: str, cycle: int) -> np.ndarray:
        """``t7``, ``T[3]``, a number, ``-x`` or ``<factor>*x``."""
        try:
            return np.float64(float(a))
        except ValueError:
            pass
        if "*" in a:
            factor, base = a.split("*", 1)
            return float(factor) * operand(base, cycle)
        if a.startswith("-"):
            return -operand(a[1:], cycle)
        if a.endswith("]"):
            port, index = a[:-1].split("[")
            return inputs[port][int(index)]
        value, ready = values[a]
        assert ready <= cycle, f"{a} is read in cycle {cycle}, ready in cycle {ready}"
        return value

    busy = set()
    for slot in data["slots"]:  # in cycle order
        cycle, processor = slot["cycle"], slot["processor"]
        assert 1 <= processor <= data["processors"] and (cycle, processor) not in busy
        busy.add((cycle, processor))
        value = _JSON_OPS[slot["op"]](*[operand(a, cycle) for a in slot["operands"]])
        values[slot["instruction"]] = (value, cycle + data["latency"][CLASS_OF[slot["op"]]])
    assert max((r for _, r in values.values()), default=1) - 1 == data["cycles"]
    end = data["cycles"] + 1
    return {
        port: np.array([operand(a, end) for a in elements])
        for port, elements in data["outputs"].items()
    }


@pytest.mark.parametrize("name", ["ht_normalize", "qv_from_ht", "qv_apply_normalized", "puma_ik"])
def test_a_schedule_runs_from_its_json_alone(name: str) -> None:
    op = CATALOGUE.get(name) or PUMA_IK
    k = reassociate(optimize(lower(op)))
    rng = np.random.default_rng(5)
    inputs = {p.name: rng.normal(size=(p.layout.size, 1)) for p in k.inputs}
    if name == "qv_from_ht":
        inputs = {"T": np.stack([rigid_ht(rng)], axis=1)}
    for schedule in (optimal_schedule(k, 3).schedule, list_schedule(k, 2, MODERN)):
        got = run_json(schedule.to_json(), {p: x[:, 0] for p, x in inputs.items()})
        want = simulate(schedule, inputs)
        assert set(got) == set(want)
        for port in want:
            np.testing.assert_array_equal(got[port], want[port][:, 0])


def _tiny_kernel() -> Kernel:
    """out = [x*x * 2^-20 + 0.1, -(x*x) * 2^-20]: a literal and a scaling that %g rounds."""
    x = Input("x", 0)
    body = (
        Instr(Temp(0), Op.MUL, (x, x)),
        Instr(Temp(1), Op.SCALE, (Temp(0), 2.0**-20)),
        Instr(Temp(2), Op.ADD, (Temp(1), 0.1)),
        Instr(Temp(3), Op.SCALE, (Temp(1), -1.0)),
    )
    k = Kernel("tiny", (Port("x", Vec(1)),), (Port("out", Vec(2)),), body,
               (("out", 0, Temp(2)), ("out", 1, Temp(3))))  # fmt: skip
    verify(k)
    return k


def test_numbers_are_printed_exactly() -> None:
    s = list_schedule(_tiny_kernel(), 1)
    text, data = s.listing(), json.loads(s.to_json())
    assert "t2 = 9.5367431640625e-07*t0 + 0.1" in text
    assert "out = [t2, -9.5367431640625e-07*t0]" in text
    assert data["slots"][1]["operands"] == ["9.5367431640625e-07*t0", "0.1"]
    assert data["outputs"] == {"out": ["t2", "-9.5367431640625e-07*t0"]}
    assert float("9.5367431640625e-07") == 2.0**-20
    x = np.array([3.0])
    np.testing.assert_array_equal(
        run_json(s.to_json(), {"x": x})["out"], simulate(s, {"x": x})["out"]
    )


def test_schedule_carries_its_kernel_and_proof() -> None:
    k = kernel("qv_apply", True)
    opt = optimal_schedule(k, 9)
    assert opt.schedule.kernel is k and opt.schedule.kernel_name == "qv_apply"
    assert opt.schedule.proved and json.loads(opt.schedule.to_json())["proved"] is True
    validate(opt.schedule)
    assert list_schedule(k, 1).proved  # one processor: the work bound is met


# ---- doublings as operations (the paper's accounting, Procedure 2) -------------------------


@pytest.mark.parametrize("name", ["qv_apply", "qv_compose", "qv_inverse", "qv_apply_normalized"])
def test_doublings_as_operations_keep_the_values(name: str) -> None:
    """The transformed kernel computes what the kernel does, on the simulator."""
    k = kernel(name, True)
    doubled = doublings_as_operations(k)
    assert not any(i.op is Op.SCALE and abs(float(i.args[1])) != 1.0 for i in doubled.body)  # type: ignore[arg-type]
    inputs, expected = random_inputs(name, 20, seed=3)
    for p in (1, 4, 9):
        before = simulate(list_schedule(k, p), inputs)["out"]
        after = simulate(optimal_schedule(doubled, p).schedule, inputs)["out"]
        np.testing.assert_allclose(after, before, rtol=1e-14, atol=1e-14)
        np.testing.assert_allclose(after, expected, rtol=1e-12, atol=1e-12)


def test_doublings_take_slots_negations_stay_free() -> None:
    """2u and 2s once each, as in step 2 of Procedure 2; a negation is no operation."""
    assert doublings(kernel("qv_apply", True)) == 4  # 2s, 2u_x, 2u_y, 2u_z
    plain = kernel("ht_apply", True)
    assert doublings(plain) == 0 and doublings_as_operations(plain) is plain
    x = Input("x", 0)
    body = (
        Instr(Temp(0), Op.MUL, (x, x)),
        Instr(Temp(1), Op.SCALE, (Temp(0), -1.0)),
        Instr(Temp(2), Op.SCALE, (Temp(0), 0.5)),
        Instr(Temp(3), Op.SUB, (Temp(2), Temp(1))),
    )
    k = Kernel("halves", (Port("x", Vec(1)),), (Port("out", Vec(2)),), body,
               (("out", 0, Temp(3)), ("out", 1, Temp(1))))  # fmt: skip
    verify(k)
    doubled = doublings_as_operations(k)
    assert [i.op for i in doubled.body] == [Op.MUL, Op.SCALE, Op.MUL, Op.SUB]
    assert dag(k).work == 2 and dag(doubled).work == 3
    xs = {"x": np.array([[3.0, -0.25]])}
    np.testing.assert_array_equal(simulate(list_schedule(doubled, 1), xs)["out"],
                                  simulate(list_schedule(k, 1), xs)["out"])  # fmt: skip


@pytest.mark.parametrize(("name", "cycles", "procs"), [("qv_apply", 6, 7), ("qv_compose", 5, 14)])
def test_doublings_counted_need_more_processors(name: str, cycles: int, procs: int) -> None:
    """With doublings as operations: QV apply in the paper's 6 cycles on 7 processors,
    QV compose in 5 cycles on 14 (free doublings: 6 and 13)."""
    doubled = doublings_as_operations(kernel(name, True))
    fits = optimal_schedule(doubled, procs)
    validate(fits.schedule)
    assert fits.schedule.cycles <= cycles
    fewer = optimal_schedule(doubled, procs - 1)
    assert fewer.proved and fewer.schedule.cycles > cycles
