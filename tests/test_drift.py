"""The drift study (issue 13): the reduced study, the stated policy, the corrections,
and the instability that makes the policy necessary."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from spatialgen.corrections import CORRECTIONS
from spatialgen.drift import published
from spatialgen.drift.chains import chain, jit_kernel
from spatialgen.drift.cli import main
from spatialgen.drift.render import render_markdown, write_plot
from spatialgen.drift.study import (
    NEVER,
    POLICY,
    QUICK,
    TOLERANCE,
    Series,
    Study,
    StudyConfig,
    run_study,
)
from spatialgen.drift.theory import fixed_growth, fixed_growth_series, random_growth
from spatialgen.errors import UserError
from spatialgen.pipeline import compile_operation
from spatialgen.samples import sample_inputs

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def quick() -> tuple[Study, float]:
    return run_study(QUICK), 0.0


def _series(study: Study, rep: str, method: str, period: int, dtype: str, kind: str) -> Series:
    return next(
        s
        for s in study.series
        if (s.rep, s.method, s.period, s.dtype, s.kind) == (rep, method, period, dtype, kind)
    )


def test_reduced_study_is_the_quick_one(quick: tuple[Study, float]) -> None:
    study, _ = quick
    assert study.config.steps == 100_000
    text = render_markdown(study)
    assert "| HT | float64 | paper's | every 10 steps |" in text
    assert "| `ht_normalize_first_order` | - | 21 mul, 14 add |" in text
    assert "agrees (within 10%)" in text


def test_stated_policy_holds_for_1e5_steps(quick: tuple[Study, float]) -> None:
    study, _ = quick
    for (rep, dtype), period in POLICY.items():
        for method in ("paper", "first-order"):
            for kind in ("fixed", "random"):
                s = _series(study, rep, method, period, dtype, kind)
                assert s.steps[-1] == 100_000
                assert s.peak[-1] <= TOLERANCE[dtype], (rep, method, dtype, kind)
                assert s.error[-1] < 1e3 * TOLERANCE[dtype]  # and the rotation stays right


def test_measured_policy_is_the_stated_one(quick: tuple[Study, float]) -> None:
    study, _ = quick
    for p in study.policies:  # within 1e5 steps, at least as long as over 1e6
        assert p.period is not None, p
        assert p.period == NEVER or p.period >= POLICY[p.rep, p.dtype], p
        if p.rep == "HT" and p.dtype == "float64":  # set by random steps, seen within 1e5
            assert p.period == POLICY[p.rep, p.dtype], p


def test_plain_ht_chain_blows_up(quick: tuple[Study, float]) -> None:
    study, _ = quick
    for dtype in TOLERANCE:
        s = _series(study, "HT", "none", NEVER, dtype, "random")
        passed = s.steps[np.argmax(s.defect > TOLERANCE[dtype])]
        assert passed < 80  # 1.32 per step from rounding: 1e-12 after about 30 steps
        assert s.peak[-1] >= 0.5  # then collapses (|o| -> 0) or overflows
    qv = _series(study, "QV", "none", NEVER, "float64", "random")
    r3 = _series(study, "R3", "none", NEVER, "float64", "random")
    assert qv.peak[-1] < 1e-12 and r3.peak[-1] < 1e-12  # the others do not


def test_growth_rate_derived_beside_measured(quick: tuple[Study, float]) -> None:
    g = quick[0].growth
    assert 1.30 < g.random_derived < 1.34
    assert abs(g.random_measured - g.random_derived) < 0.03
    assert g.left_peak < 1e-12  # X <- S X never recovers its own n


def test_fixed_growth_series() -> None:
    axis = np.array([1.0, 2.0, 3.0])
    assert fixed_growth_series(axis) == pytest.approx(13 / 28)
    for phi in (0.01, 0.0137, 0.03):
        assert (fixed_growth(axis, phi) - 1) / phi**2 == pytest.approx(13 / 28, rel=0.03)
    assert fixed_growth(np.array([1.0, 0.0, 0.0]), 0.1) == pytest.approx(1.0)  # about n
    assert random_growth(seed=1, chains=500, steps=120) == pytest.approx(1.32, abs=0.02)


def test_corrections_counts() -> None:
    counts = {name: compile_operation(op).paper for name, op in CORRECTIONS.items()}
    q, h = counts["quat_normalize_first_order"], counts["ht_normalize_first_order"]
    assert (q.mul, q.add, q.sqrt, q.div) == (8, 4, 0, 0)
    assert (h.mul, h.add, h.sqrt, h.div) == (21, 14, 0, 0)


@pytest.mark.parametrize("name", sorted(CORRECTIONS))
def test_corrections_agree_with_references(name: str) -> None:
    op = CORRECTIONS[name]
    assert op.reference is not None
    inputs = sample_inputs(op, 200, seed=3)
    (arg,) = inputs.values()
    arg += np.random.default_rng(4).normal(scale=1e-3, size=arg.shape)  # off the unit set
    want = op.reference(arg)
    kernel = jit_kernel(name, False)
    got = np.empty_like(arg)
    for i in range(len(arg)):
        kernel(arg[i], got[i])
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-14)


def test_corrections_converge_quadratically() -> None:
    q = np.array([1.0, 2.0, -1.0, 0.5]) / np.sqrt(6.25) * (1 + 1e-4)
    out = np.empty(4)
    jit_kernel("quat_normalize_first_order", False)(q, out)
    e = q @ q - 1
    assert out @ out - 1 == pytest.approx(-(3 * e**2 - e**3) / 4, rel=1e-6)
    T = np.array([0.0, 1.0, 1e-4, 0.0, 2e-4, 1.0 + 3e-4, 1.0, 2.0, 3.0])
    U = np.empty(9)
    jit_kernel("ht_normalize_first_order", False)(T, U)
    o, a = U[0:3], U[3:6]
    assert max(abs(o @ o - 1), abs(a @ a - 1), abs(o @ a)) < 1e-6
    assert np.array_equal(U[6:], T[6:])


def test_chain_kernels_are_the_generated_ones() -> None:
    import spatialkernels.batch as batch
    import spatialkernels.numba as generated

    rng = np.random.default_rng(5)
    for name, size, n_in in (
        ("ht_compose", 9, 2), ("qv_compose", 7, 2), ("ht_normalize", 9, 1),
        ("quat_normalize", 4, 1),
    ):  # fmt: skip
        args = [rng.normal(size=size) for _ in range(n_in)]
        mine, theirs = np.empty(size), np.empty(size)
        jit_kernel(name, False)(*args, mine)
        getattr(generated, name)(*args, theirs)
        assert np.array_equal(mine, theirs), name
        args32 = [a.astype(np.float32) for a in args]
        mine32 = np.empty(size, dtype=np.float32)
        jit_kernel(name, True)(*args32, mine32)
        assert np.array_equal(mine32, getattr(batch, f"{name}_f32")(*args32)), name


def test_control_chain_is_compiled() -> None:
    assert chain("R3", False) is chain("R3", False)


def test_plot_and_command(quick: tuple[Study, float], tmp_path: Path) -> None:
    svg = tmp_path / "drift.svg"
    write_plot(quick[0], svg)
    assert svg.read_text().startswith("<svg")
    with pytest.raises(UserError):
        write_plot(quick[0], tmp_path / "drift.gif")
    with pytest.raises(SystemExit) as done:
        main(["--help"])
    assert done.value.code == 0
    for steps in ("5", "1000000001", "100000000000000"):
        with pytest.raises(UserError, match="give from 10 to 1,000,000,000 steps"):
            main(["--steps", steps])
    with pytest.raises(UserError):
        main(["--out", str(tmp_path / "x.bmp")])
    with pytest.raises(UserError):
        StudyConfig(periods=(-1,))


def test_published_study_is_current_on_a_generic_cpu(tmp_path: Path) -> None:
    """The full study, recomputed with Numba compiling for a generic x86-64 (no
    AVX), gives the committed section and plot byte for byte: its figures do not
    depend on the machine's vector units (nor on this one's numba cache)."""
    env = {**os.environ, "NUMBA_CPU_NAME": "generic", "NUMBA_CACHE_DIR": str(tmp_path)}
    done = subprocess.run(
        [str(Path(sys.executable).parent / "spatialgen"), "drift", "--check"],
        cwd=REPO, env=env, capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    assert "current" in done.stdout


def test_the_report_publishes_the_study_and_its_plot() -> None:
    data = published.published()
    report = (REPO / "generated" / "report.md").read_text(encoding="utf-8")
    assert report.endswith(data[published.SECTION])
    assert f"]({published.PLOT})" in data[published.SECTION]
    plot = (REPO / "generated" / published.PLOT).read_text(encoding="utf-8")
    assert plot == data[published.PLOT] and plot.startswith("<svg")
    for dtype, rep in (("float64", "HT"), ("float32", "QV")):  # the policy is in the section
        k = POLICY[(rep, dtype)]
        assert f"| {rep} | {dtype} | paper's | every {k} steps |" in data[published.SECTION]


def test_check_and_update_refuse_another_study() -> None:
    refused = (["--check", "--quick"], ["--update", "--steps", "100"], ["--check", "--seed", "1"])
    for flags in refused:
        with pytest.raises(UserError, match="published study"):
            main(flags)
