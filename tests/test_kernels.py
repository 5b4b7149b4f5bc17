"""Every catalogue kernel, in every target, against its independent numpy reference.

The kernels are those of the committed ``generated/`` folder (see conftest.py).
Random cases come from :func:`spatialgen.samples.sample_inputs` (a quarter of the
rotations within 1e-7 of the identity, a quarter within 1e-7 of a half turn);
the operators that a kernel normalizes are first made non-unit, so that the
normalization has something to repair. Then: exact half turns, where matrix to
quaternion conversions are most fragile, and the zero operator, whose
normalization is 0/0 and must give NaN rather than raise.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest
import spatialkernels

from spatialgen.catalogue import CATALOGUE
from spatialgen.pipeline import default_operations
from spatialgen.references import REFERENCES
from spatialgen.samples import sample_inputs
from spatialgen.spec import HT, QV, Layout, Quat4
from spatialgen.verify import TOLERANCE, Kernel, relative_error, run_kernel

CASES = 2000
KernelTable = dict[str, Kernel]

# The operators each kernel normalizes, made non-unit in the random cases. In
# qv_compose_normalized only B's quaternion is: the kernel normalizes the product
# q_A q_B, but rotates p_B by q_A as given, which is a rotation only for a unit q_A.
PERTURBED: dict[str, tuple[str, ...]] = {
    "ht_normalize": ("T",),
    "ht_apply_normalized": ("T",),
    "ht_compose_normalized": ("T", "U"),
    "ht_inverse_normalized": ("T",),
    "quat_normalize": ("q",),
    "qv_apply_normalized": ("T",),
    "qv_compose_normalized": ("B",),
    "qv_inverse_normalized": ("A",),
}
PERTURBED |= {f"{name}_scaled": ports for name, ports in PERTURBED.items()}

# A largest-magnitude component is within this of the largest component when
# it is positive up to a tie (|x| = |y| for a half turn about (1, -1, 0)).
TIE = 1e-12


def _perturb(layout: Layout, x: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """The rotational part of each case scaled by a factor in [0.5, 2]; the second
    half of the cases also jittered by 1e-3 (the first half holds the near-identity
    and near-half-turn cases of sample_inputs, kept on their directions)."""
    cols = {Quat4: 4, QV: 4, HT: 6}[layout]
    n = len(x)
    x = x.copy()
    x[:, :cols] *= rng.uniform(0.5, 2.0, size=(n, 1))
    x[n // 2 :, :cols] += rng.normal(scale=1e-3, size=(n - n // 2, cols))
    return x


@functools.cache
def random_cases(name: str) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """The random inputs of kernel ``name`` and the reference's output."""
    op = CATALOGUE[name]
    seed = list(CATALOGUE).index(name)
    inputs = sample_inputs(op, CASES, seed=seed)
    rng = np.random.default_rng(1000 + seed)
    for port in op.inputs:
        if port.name in PERTURBED.get(name, ()):
            inputs[port.name] = _perturb(port.layout, inputs[port.name], rng)
    if "axis_angle" in name:  # the axis must be a unit vector
        inputs["k"] /= np.linalg.norm(inputs["k"], axis=1, keepdims=True)
    want = REFERENCES[name](*[inputs[p.name] for p in op.inputs])
    return inputs, want


def _run(kernels: KernelTable, name: str, inputs: dict[str, np.ndarray]) -> np.ndarray:
    return run_kernel(kernels[name], CATALOGUE[name], inputs)["out"]


def test_every_operation_has_a_reference() -> None:
    assert set(REFERENCES) == set(CATALOGUE)


def test_generated_package_lists_every_operation() -> None:
    assert tuple(default_operations()) == spatialkernels.KERNELS


def test_random_cases_are_not_unit_where_normalized() -> None:
    """The perturbation really leaves the normalized operators off the unit sphere."""
    for name, ports in PERTURBED.items():
        inputs, _ = random_cases(name)
        for port in ports:
            width = 4 if name.startswith("q") else 3  # a quaternion, or the o of an HT
            norms = np.linalg.norm(inputs[port][:, :width], axis=1)
            assert np.abs(norms - 1.0).max() > 0.4, (name, port)


@pytest.mark.parametrize("name", list(CATALOGUE))
def test_kernel_matches_reference(name: str, target: str, target_kernels: KernelTable) -> None:
    inputs, want = random_cases(name)
    got = _run(target_kernels, name, inputs)
    err = relative_error(got, want)
    per_case = np.nan_to_num(np.abs(got - want) / np.maximum(1.0, np.abs(want)), nan=np.inf)
    worst = int(np.argmax(per_case.max(axis=1)))
    case = {k: v[worst].tolist() for k, v in inputs.items()}
    assert err <= TOLERANCE, (
        f"{name} ({target}): relative error {err:.3g} on {CASES} cases; worst case {case}: "
        f"got {got[worst].tolist()}, want {want[worst].tolist()}"
    )


# ---- exact half turns and the identity --------------------------------------------------------

_S2, _S3 = np.sqrt(0.5), np.sqrt(1.0 / 3.0)
HALF_TURN_AXES = np.array(
    [[1, 0, 0], [0, 1, 0], [0, 0, 1], [_S2, _S2, 0], [_S2, -_S2, 0], [_S3, _S3, _S3]]
)


def special_rotations() -> tuple[np.ndarray, np.ndarray]:
    """The identity and half turns about x, y, z, (1,1,0), (1,-1,0), (1,1,1): their
    quaternions (M, 4) and their matrices (M, 3, 3), the latter by the closed form
    ``2 k k^T - I`` of a half turn."""
    quats = np.vstack([[1.0, 0, 0, 0], np.hstack([np.zeros((6, 1)), HALF_TURN_AXES])])
    mats = np.concatenate(
        [np.eye(3)[None], 2 * np.einsum("ni,nj->nij", HALF_TURN_AXES, HALF_TURN_AXES) - np.eye(3)]
    )
    return quats, mats


def _special_inputs() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Quaternions, matrices and translations of the special rotations."""
    q, R = special_rotations()
    p = np.random.default_rng(3).normal(size=(len(q), 3))
    return q, R, p


def _check_up_to_sign(got_q: np.ndarray, want_q: np.ndarray, where: str) -> None:
    """q and -q are the same rotation: align want's sign with got's, then compare;
    and check the catalogue's convention, the largest-magnitude component positive."""
    sign = np.sign(np.einsum("ni,ni->n", got_q, want_q))[:, None]
    assert relative_error(got_q, sign * want_q) <= TOLERANCE, where
    assert np.all(got_q.max(axis=1) >= np.abs(got_q).max(axis=1) - TIE), where


@pytest.mark.parametrize("name", ["qv_from_ht", "qv_from_mat34"])
def test_quaternion_of_special_rotations(
    name: str, target: str, target_kernels: KernelTable
) -> None:
    q, R, p = _special_inputs()
    if name == "qv_from_ht":
        inputs = {"T": np.hstack([R[:, :, 1], R[:, :, 2], p])}
    else:
        inputs = {"M": np.concatenate([R, p[:, :, None]], axis=2).reshape(len(R), 12)}
    got = _run(target_kernels, name, inputs)
    _check_up_to_sign(got[:, :4], q, f"{name} ({target})")
    assert relative_error(got[:, 4:], p) <= TOLERANCE


@pytest.mark.parametrize("name", ["qv_from_ht", "qv_from_mat34"])
def test_quaternion_sign_convention_on_random_cases(
    name: str, target: str, target_kernels: KernelTable
) -> None:
    inputs, _ = random_cases(name)
    got_q = _run(target_kernels, name, inputs)[:, :4]
    assert np.all(got_q.max(axis=1) >= np.abs(got_q).max(axis=1) - TIE)


def test_ht_from_qv_of_special_rotations(target: str, target_kernels: KernelTable) -> None:
    q, R, p = _special_inputs()
    want = np.hstack([R[:, :, 1], R[:, :, 2], p])
    for sign in (1.0, -1.0):  # q and -q give the same transform
        got = _run(target_kernels, "ht_from_qv", {"T": np.hstack([sign * q, p])})
        assert relative_error(got, want) <= TOLERANCE, (target, sign)


def test_quat_rotate_of_special_rotations(target: str, target_kernels: KernelTable) -> None:
    q, R, _ = _special_inputs()
    for v in np.random.default_rng(4).normal(size=(5, 3)):
        got = _run(target_kernels, "quat_rotate", {"q": q, "v": np.tile(v, (len(q), 1))})
        assert relative_error(got, R @ v) <= TOLERANCE, (target, v)


def test_references_of_special_rotations() -> None:
    """The references themselves agree with the closed forms of the half turns."""
    q, R, p = _special_inputs()
    ht = np.hstack([R[:, :, 1], R[:, :, 2], p])
    m34 = np.concatenate([R, p[:, :, None]], axis=2).reshape(len(R), 12)
    _check_up_to_sign(REFERENCES["qv_from_ht"](ht)[:, :4], q, "qv_from_ht")
    _check_up_to_sign(REFERENCES["qv_from_mat34"](m34)[:, :4], q, "qv_from_mat34")
    assert relative_error(REFERENCES["ht_from_qv"](np.hstack([q, p])), ht) <= TOLERANCE
    assert relative_error(REFERENCES["qv_to_mat34"](np.hstack([q, p])), m34) <= TOLERANCE
    v = np.random.default_rng(4).normal(size=(len(q), 3))
    want = np.einsum("nij,nj->ni", R, v)
    assert relative_error(REFERENCES["quat_rotate"](q, v), want) <= TOLERANCE


# ---- the zero operator ------------------------------------------------------------------------


def zero_operator_cases() -> dict[str, tuple[dict[str, np.ndarray], np.ndarray]]:
    """Per normalizing kernel: inputs whose normalized operator is zero, and the
    expected output, NaN wherever it depends on that operator's direction. A
    translation that is only passed through or added stays finite."""
    rng = np.random.default_rng(5)
    p, v = rng.normal(size=3), rng.normal(size=3)
    nan3, nan4, nan6 = np.full(3, np.nan), np.full(4, np.nan), np.full(6, np.nan)
    unit_ht = sample_inputs(CATALOGUE["ht_inverse"], 8, seed=5)["T"][-1]
    unit_qv = sample_inputs(CATALOGUE["qv_inverse"], 8, seed=5)["A"][-1]
    zero_ht = np.concatenate([np.zeros(6), p])
    zero_qv = np.concatenate([np.zeros(4), p])
    # the composed translations do not go through the normalization
    ht_p = REFERENCES["ht_apply"](unit_ht[None], p[None])[0]
    qv_p = REFERENCES["qv_apply"](unit_qv[None], p[None])[0]
    return {
        "quat_normalize": ({"q": np.zeros(4)}, nan4),
        "ht_normalize": ({"T": zero_ht}, np.concatenate([nan6, p])),
        "ht_apply_normalized": ({"T": zero_ht, "v": v}, nan3),
        "ht_inverse_normalized": ({"T": zero_ht}, np.full(9, np.nan)),
        "ht_compose_normalized": ({"T": unit_ht, "U": zero_ht}, np.concatenate([nan6, ht_p])),
        "qv_apply_normalized": ({"T": zero_qv, "v": v}, nan3),
        "qv_inverse_normalized": ({"A": zero_qv}, np.full(7, np.nan)),
        "qv_compose_normalized": ({"A": unit_qv, "B": zero_qv}, np.concatenate([nan4, qv_p])),
    }


@pytest.mark.parametrize("name", list(zero_operator_cases()))
def test_zero_operator_gives_nan(name: str, target: str, target_kernels: KernelTable) -> None:
    inputs, want = zero_operator_cases()[name]
    got = _run(target_kernels, name, {k: v[None] for k, v in inputs.items()})[0]
    np.testing.assert_array_equal(np.isnan(got), np.isnan(want), err_msg=f"{name} ({target})")
    finite = ~np.isnan(want)
    assert relative_error(got[finite], want[finite]) <= TOLERANCE, f"{name} ({target})"
