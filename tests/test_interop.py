"""The generated package among numpy's and scipy's: one gufunc per kernel with a
float32 and a float64 loop under its public name; ``spatialkernels.poses``
against scipy on random poses, in every order of the quaternion, shape and
dtype; the package's version and its PEP 561 marker."""

from __future__ import annotations

from importlib import resources

import numpy as np
import pytest
import spatialkernels
import spatialkernels.batch as nb
from spatialkernels import poses

import spatialgen

transform = pytest.importorskip("scipy.spatial.transform")
N = 500


@pytest.fixture(scope="module")
def rigid() -> object:
    """Random rigid transforms as scipy holds them."""
    rng = np.random.default_rng(10)
    rotation = transform.Rotation.random(N, rng=rng)
    return transform.RigidTransform.from_components(rng.normal(size=(N, 3)) * 5, rotation)


def _same_rotation(a: np.ndarray, b: np.ndarray) -> None:
    """QV poses equal up to the sign of the quaternion."""
    sign = np.where(np.sum(a[..., :4] * b[..., :4], axis=-1, keepdims=True) < 0, -1.0, 1.0)
    np.testing.assert_allclose(a[..., :4], sign * b[..., :4], atol=1e-12)
    np.testing.assert_allclose(a[..., 4:], b[..., 4:], atol=1e-12)


# ---- the gufuncs --------------------------------------------------------------------------------


def test_one_gufunc_per_kernel_dispatches_on_dtype() -> None:
    T, v = poses.from_scipy(transform.Rotation.random(8, rng=1)), np.ones((8, 3))
    assert isinstance(nb.qv_apply, np.ufunc) and nb.qv_apply.types == ["ff->f", "dd->d"]
    assert nb.qv_apply(T, v).dtype == np.float64
    got32 = nb.qv_apply(T.astype(np.float32), v.astype(np.float32))
    assert got32.dtype == np.float32
    assert np.array_equal(nb.qv_apply(T, v, dtype=np.float32), got32)
    # the _f32 name is the dtype=np.float32 form: a float64 pose is taken, not refused
    assert np.array_equal(nb.qv_apply_f32(T, v), got32)
    assert nb.qv_apply(T, v.astype(np.float32)).dtype == np.float64  # numpy's promotion
    # a kernel with a shape template picks its loop the same way
    assert nb.ht_from_qv(T.astype(np.float32)).dtype == np.float32
    assert nb.ht_from_qv(T).dtype == np.float64
    assert np.array_equal(nb.ht_from_qv_f32(T), nb.ht_from_qv(T.astype(np.float32)))


def test_every_layout_numpy_accepts() -> None:
    T = poses.from_scipy(transform.Rotation.random(24, rng=2))
    v = np.random.default_rng(3).normal(size=(24, 3))
    want = nb.qv_apply(T, v)
    assert np.array_equal(nb.qv_apply(np.asfortranarray(T), np.asfortranarray(v)), want)
    cube = nb.qv_apply(T.reshape(2, 12, 7), v.reshape(2, 12, 3))
    assert np.array_equal(cube.reshape(24, 3), want)
    assert np.array_equal(nb.qv_apply(T[::-1], v[::-1]), want[::-1])


def test_names_and_errors_are_the_public_ones() -> None:
    assert nb.qv_compose.__name__ == "qv_compose" and repr(nb.qv_compose) == "<ufunc 'qv_compose'>"
    assert nb.qv_compose_parallel.__name__ == "qv_compose_parallel"
    assert nb.qv_compose_f32.__name__ == "qv_compose_f32"
    with pytest.raises(ValueError, match=r"^qv_compose: .*core dimension"):
        nb.qv_compose(np.ones((3, 7)), np.ones((3, 6)))
    with pytest.raises(TypeError, match="ufunc 'qv_compose' not supported"):
        nb.qv_compose(np.ones((3, 7), complex), np.ones((3, 7)))
    with pytest.raises(ValueError, match="QV"):
        nb.qv_compose(np.ones((3, 6)), np.ones((3, 6)))


# ---- poses against scipy ------------------------------------------------------------------------


def test_matrices_and_scipy_agree(rigid) -> None:  # noqa: ANN001
    M = rigid.as_matrix()
    qv = poses.from_scipy(rigid)
    assert qv.shape == (N, 7)
    np.testing.assert_allclose(poses.to_matrix(qv), M, atol=1e-12)
    np.testing.assert_allclose(poses.to_matrix(qv, rows=3), M[:, :3], atol=1e-12)
    _same_rotation(poses.from_matrix(M), qv)
    _same_rotation(poses.from_matrix(M[:, :3]), qv)
    _same_rotation(poses.from_matrix(np.asfortranarray(M)), qv)
    ht = poses.from_scipy(rigid, "ht")
    np.testing.assert_allclose(poses.to_matrix(ht, "ht"), M, atol=1e-12)
    np.testing.assert_allclose(poses.to_scipy(qv).as_matrix(), M, atol=1e-12)
    np.testing.assert_allclose(poses.to_scipy(ht, "ht").as_matrix(), M, atol=1e-12)
    rotation = rigid.rotation
    np.testing.assert_allclose(poses.to_rotation(qv).as_matrix(), rotation.as_matrix(),
                               atol=1e-12)  # fmt: skip
    np.testing.assert_allclose(poses.to_rotation(ht, "ht").as_matrix(), rotation.as_matrix(),
                               atol=1e-12)  # fmt: skip
    # the kernels on converted poses do what scipy does
    points = np.random.default_rng(4).normal(size=(N, 3))
    np.testing.assert_allclose(nb.qv_apply(qv, points), rigid.apply(points), atol=1e-12)


def test_the_quaternion_order_is_said(rigid) -> None:  # noqa: ANN001
    last = rigid.rotation.as_quat()  # scipy: [x, y, z, s]
    p = rigid.translation
    qv = poses.qv_from_quat(last, p, scalar_first=False)
    np.testing.assert_allclose(poses.to_matrix(qv), rigid.as_matrix(), atol=1e-12)
    first = np.concatenate([last[:, 3:], last[:, :3]], axis=1)
    assert np.array_equal(poses.qv_from_quat(first, p, scalar_first=True), qv)
    q, back = poses.qv_to_quat(qv, scalar_first=False)
    assert np.array_equal(q, last) and np.array_equal(back, p)
    assert np.array_equal(poses.qv_to_quat(qv, scalar_first=True)[0], first)
    with pytest.raises(TypeError, match="scalar_first"):
        poses.qv_from_quat(last)  # type: ignore[call-arg]
    single = poses.qv_from_quat([0.0, 0.0, 0.0, 1.0], scalar_first=False)
    assert single.tolist() == [1.0, 0, 0, 0, 0, 0, 0]


def test_float32_stays_float32_and_leading_axes_broadcast(rigid) -> None:  # noqa: ANN001
    M = rigid.as_matrix().astype(np.float32).reshape(5, 100, 4, 4)
    qv = poses.from_matrix(M)
    assert qv.dtype == np.float32 and qv.shape == (5, 100, 7)
    back = poses.to_matrix(qv)
    assert back.dtype == np.float32 and back.shape == (5, 100, 4, 4)
    np.testing.assert_allclose(back, M, atol=2e-5 * 20)
    points = np.ones((5, 100, 3), np.float32)
    assert nb.qv_apply(qv, points).dtype == np.float32
    q, p = poses.qv_to_quat(qv, scalar_first=False)
    assert q.dtype == p.dtype == np.float32
    assert poses.qv_from_quat(q, p, scalar_first=False).dtype == np.float32
    assert poses.from_matrix(np.eye(4, dtype=int)).tolist() == [1.0, 0, 0, 0, 0, 0, 0]


def test_bad_shapes_and_layouts_are_refused() -> None:
    for call, says in (
        (lambda: poses.from_matrix(np.eye(3)), r"\(\.\.\., 4, 4\)"),
        (lambda: poses.to_matrix(np.ones(9)), r"\(\.\.\., 7\)"),
        (lambda: poses.to_matrix(np.ones(7), "euler"), "'qv' or 'ht'"),
        (lambda: poses.to_matrix(np.ones(7), rows=2), "3 or 4"),
        (lambda: poses.qv_from_quat(np.ones(3), scalar_first=True), r"\(\.\.\., 4\)"),
    ):
        with pytest.raises(ValueError, match=says):
            call()
    with pytest.raises(TypeError, match="not a scipy"):
        poses.from_scipy(np.eye(4))


# ---- the package --------------------------------------------------------------------------------


def test_version_and_py_typed() -> None:
    assert spatialkernels.__version__ == spatialgen.__version__
    assert (resources.files("spatialkernels") / "py.typed").is_file()
