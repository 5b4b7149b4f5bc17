"""The gufuncs under dask: the README's recipe as written, pickling by name, and
a chunked million poses through a distributed cluster of worker processes (all
on localhost)."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
import spatialkernels.batch as nb

da = pytest.importorskip("dask.array")
N = 1_000_000


def test_kernels_pickle_by_module_and_name() -> None:
    cloudpickle = pytest.importorskip("cloudpickle")
    for k in (nb.qv_apply, nb.qv_apply_f32, nb.ht_from_qv, nb.ht_from_qv_f32_parallel,
              nb.qv_compose_parallel):  # fmt: skip
        for dumps, loads in ((pickle.dumps, pickle.loads), (cloudpickle.dumps, cloudpickle.loads)):
            data = dumps(k)
            assert b"spatialkernels.batch" in data and len(data) < 200, k
            assert loads(data) is k


def test_the_readme_recipe_runs_as_written() -> None:
    rng = np.random.default_rng(0)
    poses = rng.normal(size=(1000, 7)).astype(np.float32)
    points = rng.normal(size=(1000, 3)).astype(np.float32)
    # README: "Arrays: the batched kernels"
    T = da.from_array(poses, chunks=(250, 7))
    v = da.from_array(points, chunks=(250, 3))
    k = nb.qv_apply
    moved = da.apply_gufunc(k, k.signature, T, v, output_dtypes=v.dtype)
    got = moved.compute()
    assert got.dtype == np.float32 and np.array_equal(got, nb.qv_apply(poses, points))
    ht = da.apply_gufunc(nb.ht_from_qv, nb.ht_from_qv.signature, T, output_dtypes=T.dtype,
                         output_sizes={"ht": 9})  # fmt: skip
    assert np.array_equal(ht.compute(), nb.ht_from_qv(poses))


def test_a_million_poses_on_a_cluster_of_processes() -> None:
    distributed = pytest.importorskip("distributed")
    cluster = distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
        host="127.0.0.1", protocol="tcp",
    )  # fmt: skip
    with cluster, distributed.Client(cluster) as client:
        A = da.random.default_rng(1).normal(size=(N, 7), chunks=(250_000, 7))
        B = np.array([np.cos(0.3), 0.0, np.sin(0.3), 0.0, 1.0, 2.0, 3.0])
        composed = da.apply_gufunc(nb.qv_compose, nb.qv_compose.signature, A, B,
                                   output_dtypes=A.dtype)  # fmt: skip
        ht = da.apply_gufunc(nb.ht_from_qv, nb.ht_from_qv.signature, A, output_dtypes=A.dtype,
                             output_sizes={"ht": 9})  # fmt: skip
        a, got, got_ht = client.compute([A, composed, ht], sync=True)
        assert len(client.scheduler_info()["workers"]) == 2
    assert got.shape == (N, 7) and np.array_equal(got, nb.qv_compose(a, B))
    assert np.array_equal(got_ht, nb.ht_from_qv(a))
