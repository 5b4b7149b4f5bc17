"""Parallel schedules, their simulation and tree-height reduction (issue 3)."""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable
from functools import cache
from pathlib import Path

import numpy as np
import pytest

from spatialgen.catalogue import CATALOGUE
from spatialgen.cost import PAPER
from spatialgen.ir import Input, Instr, Kernel, Op, Temp, verify
from spatialgen.lower import lower
from spatialgen.optimize import optimize
from spatialgen.reassociate import reassociate
from spatialgen.schedule import (
    MODERN,
    NORMALIZED_STAGES,
    PAPER_MACHINE,
    PROFILES,
    Schedule,
    ScheduleError,
    Slot,
    dag,
    fuse,
    list_schedule,
    load_profile,
    min_processors,
    optimal_schedule,
    staged,
    validate,
)
from spatialgen.simulate import simulate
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
            validate(s, k)
            assert s.cycles >= d.lower_bound(p) >= d.critical_path
            assert max((sl.processor for sl in s.slots), default=0) <= p
        assert list_schedule(k, max(d.width, 1), profile).cycles == d.critical_path


@pytest.mark.parametrize("name", NAMES)
def test_exact_optimum_between_bound_and_list(name: str) -> None:
    k = kernel(name, True)
    d = dag(k)
    for p in range(1, 31):
        opt = optimal_schedule(k, p, time_limit=0.5)
        validate(opt.schedule, k)
        assert d.lower_bound(p) <= opt.lower_bound <= opt.schedule.cycles
        assert opt.schedule.cycles <= list_schedule(k, p).cycles
        if opt.proved:
            assert opt.lower_bound == opt.schedule.cycles


def test_exact_beats_list_where_list_is_not_optimal() -> None:
    k = kernel("ht_normalize")
    assert list_schedule(k, 4).cycles == 14
    opt = optimal_schedule(k, 4, time_limit=10)
    assert (opt.schedule.cycles, opt.proved) == (13, True)


@pytest.mark.parametrize("name", NAMES)
def test_min_processors_reaches_critical_path(name: str) -> None:
    k = kernel(name, True)
    m = min_processors(k, time_limit=2)
    validate(m.schedule, k)
    assert m.schedule.cycles == dag(k).critical_path
    assert m.schedule.P == m.P
    if m.proved and m.P > 1:
        fewer = optimal_schedule(k, m.P - 1, time_limit=2)
        assert not fewer.proved or fewer.schedule.cycles > m.schedule.cycles


@pytest.mark.parametrize(
    ("name", "procs", "cycles"),
    [("quat_mul", 16, 3), ("quat_normalize", 4, 5), ("ht_normalize", 6, 12), ("ht_apply", 9, 4)],
)
def test_paper_parallel_figures(name: str, procs: int, cycles: int) -> None:
    """Procedure 4, Sec. 4.3.4 (both normalizations) and Procedure 1, reproduced."""
    m = min_processors(kernel(name, True))
    assert (m.P, m.schedule.cycles, m.proved) == (procs, cycles, True)


def test_staged_adds_cycles_and_takes_larger_processor_count() -> None:
    first, second = NORMALIZED_STAGES["qv_apply_normalized"]
    st = staged(kernel(first, True), kernel(second, True))
    assert st.cycles == st.first.cycles + st.second.cycles
    assert st.procs == max(st.first.procs, st.second.procs)
    assert (st.first.procs, st.first.cycles) == (4, 5)
    fused = min_processors(kernel("qv_apply_normalized", True))
    assert fused.schedule.cycles <= st.cycles


@pytest.mark.parametrize("name", sorted(NORMALIZED_STAGES))
def test_fused_stages_compute_the_normalized_operation(name: str) -> None:
    first, second = NORMALIZED_STAGES[name]
    fused = fuse(kernel(first), kernel(second), normalization_first=first.endswith("normalize"))
    whole = kernel(name)
    assert PAPER.count(fused) == PAPER.count(whole)
    assert dag(fused).critical_path <= staged(kernel(first), kernel(second)).cycles
    rng = np.random.default_rng(11)
    inputs = {p.name: rng.normal(size=(p.layout.size, 20)) for p in whole.inputs}
    np.testing.assert_allclose(
        simulate(list_schedule(fused, 7), fused, inputs)["out"],
        simulate(list_schedule(whole, 7), whole, inputs)["out"],
        rtol=1e-10,
        atol=1e-10,
    )


def test_listing_and_json() -> None:
    k = kernel("qv_apply")
    s = list_schedule(k, 9)
    text = s.listing()
    assert text.splitlines()[0].startswith("qv_apply: 9 processors, 6 cycles")
    assert "  1. [9]" in text and "2*t" in text  # a free doubling folded into its reader
    data = json.loads(s.to_json())
    assert data["processors"] == 9 and data["cycles"] == 6
    assert len(data["slots"]) == dag(k).work
    assert {"instruction", "cycle", "processor", "operands"} <= set(data["slots"][0])


# ---- simulation ----------------------------------------------------------------------------


@pytest.mark.parametrize("name", sorted(REFERENCES))
def test_simulation_matches_numpy_reference(name: str) -> None:
    inputs, expected = random_inputs(name, 40, seed=len(name))
    for reassociated in (False, True):
        k = kernel(name, reassociated)
        for profile in (PAPER_MACHINE, MODERN):
            for p in (1, 3, 9, 30):
                out = simulate(list_schedule(k, p, profile), k, inputs)["out"]
                np.testing.assert_allclose(out, expected, rtol=1e-12, atol=1e-12)
        out = simulate(min_processors(k).schedule, k, inputs)["out"]
        np.testing.assert_allclose(out, expected, rtol=1e-12, atol=1e-12)


def test_simulation_of_branching_conversion() -> None:
    """qv_from_ht (comparisons and selections): the quaternion gives back the rotation."""
    rng = np.random.default_rng(7)
    ts = [rigid_ht(rng) for _ in range(30)]
    k = kernel("qv_from_ht")
    out = simulate(list_schedule(k, 5), k, {"T": np.stack(ts, axis=1)})["out"]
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
            simulate(bad, k, inputs)
        with pytest.raises(ScheduleError):
            validate(bad, k)


def test_hand_written_schedule_runs() -> None:
    x = Input("x", 0)
    body = (Instr(Temp(0), Op.MUL, (x, x)), Instr(Temp(1), Op.SCALE, (Temp(0), -1.0)))
    port = Port("x", Vec(1))
    k = Kernel("neg_square", (port,), (Port("out", Vec(1)),), body, (("out", 0, Temp(1)),))
    verify(k)
    s = Schedule(k.name, PAPER_MACHINE, 1, 1, (Slot(body[0], 1, 1),), (body[1],))
    validate(s, k)
    assert simulate(s, k, {"x": np.array([3.0])})["out"][0] == -9.0
    with pytest.raises(ScheduleError, match="never computed"):
        simulate(dataclasses.replace(s, cycles=0, slots=()), k, {"x": np.array([3.0])})
    with pytest.raises(ScheduleError, match="not ready before cycle 5"):  # a 4-cycle multiply
        simulate(dataclasses.replace(s, profile=MODERN), k, {"x": np.array([3.0])})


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
        out = simulate(list_schedule(kk, 4), kk, {"x": x})["out"][0]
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


@pytest.mark.parametrize(
    ("text", "why"),
    [
        (GOOD.replace("cmp = 1", "cmp = 1\nfma = 4"), "unknown operation class fma"),
        (GOOD.replace("mul = 3", "mul = 0"), "mul must be a positive integer"),
        (GOOD.replace("mul = 3", "mul = -2"), "mul must be a positive integer"),
        (GOOD.replace("mul = 3", "mul = 2.5"), "mul must be a positive integer"),
        (GOOD.replace("mul = 3", "mul = true"), "mul must be a positive integer"),
        (GOOD.replace("mul = 3", 'mul = "3"'), "mul must be a positive integer"),
        (GOOD.replace("trig = 30\n", ""), "no latency for trig"),
        (GOOD.replace("[latency]", "[latencies]"), "needs a \\[latency\\] table"),
        (GOOD.replace("add = 3", "add = "), "not a TOML file"),
    ],
)
def test_bad_profiles_rejected(tmp_path: Path, text: str, why: str) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ValueError, match=why):
        load_profile(path)
