"""Distributed mapping on a local Dask cluster of 2 worker processes (issue 7)."""

import time

import numpy as np
import pytest

from gpmap3d import GPMap, InputError, config
from gpmap3d.blocks import extended_members, make_chunks
from gpmap3d.engine import ScanProblem

from .conftest import BS, HP, RES

distributed = pytest.importorskip("distributed")


@pytest.fixture(scope="module")
def client():
    cluster = distributed.LocalCluster(
        n_workers=2,
        threads_per_worker=1,
        processes=True,
        host="127.0.0.1",
        dashboard_address=None,
    )
    with distributed.Client(cluster) as c:
        yield c
    cluster.close()


@pytest.mark.parametrize("update", ["cell", "block"])
def test_dask_map_equals_local_map(client, small_scans, update):
    kw = dict(hyperparameters=HP, max_points_per_gp=60, update=update, seed=2)
    local, dist = GPMap(RES, BS, **kw), GPMap(RES, BS, **kw, executor=client)
    for p, o in small_scans:
        a, b = local.update(p, o).last_update_, dist.update(p, o).last_update_
        assert (a.n_blocks, a.n_chunks) == (b.n_blocks, b.n_chunks)
    ca, cb = local.cells(), dist.cells()
    np.testing.assert_array_equal(ca.xyz, cb.xyz)
    # Workers run BLAS single-threaded, so sums may round differently in the last bits;
    # a variance is k0 minus a sum, so its round-off scales with the prior variance k0.
    k0 = HP["sigma_f"] ** 2
    np.testing.assert_allclose(cb.mean, ca.mean, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(cb.var, ca.var, rtol=1e-12, atol=1e-12 * k0)


def test_scheduler_address(client, small_scans):
    m = GPMap(RES, BS, hyperparameters=HP, executor=client.scheduler.address)
    try:
        assert m.update(*small_scans[0]).last_update_.n_blocks > 0
    finally:
        m.executor.close()


def test_unreachable_scheduler_fails_after_bounded_wait():
    t0 = time.perf_counter()
    with config.override(dask_timeout=1.0):
        with pytest.raises(InputError, match="cannot reach the Dask scheduler"):
            GPMap(executor="tcp://127.0.0.1:9")  # discard port: nothing listens
    assert time.perf_counter() - t0 < 30


def test_bad_executor():
    with pytest.raises(InputError, match="executor"):
        GPMap(executor=42)


def test_a_task_carries_only_its_chunks(small_scans):
    """A batch's sub-problem holds its chunks' points and blocks, not the whole scan."""
    import torch

    from gpmap3d.scans import Scan, training_data

    m = GPMap(RES, BS, hyperparameters=HP, max_points_per_gp=60)
    X, y = training_data(Scan.from_arrays(*small_scans[0], gap=m.gap), m.gap)
    targets, members = extended_members(m.grid.blocks_of_cells(m.grid.cells_of(X)))
    chunks = make_chunks(targets, members, 60, np.random.default_rng(0))
    keys = np.stack(np.unravel_index(np.arange(chunks.n_blocks), (chunks.n_blocks, 1, 1)), 1)
    p = ScanProblem(
        X=torch.as_tensor(X),
        y=torch.as_tensor(y),
        chunks=chunks,
        origins=torch.as_tensor(keys, dtype=torch.float64),
        offsets=torch.as_tensor(m.grid.cell_offsets()),
        kernel=m.kernel,
        theta=m._theta,
    )
    idx = np.arange(3)
    sub = p.subset(idx)
    used = np.unique(chunks.members[idx][chunks.members[idx] >= 0])
    assert len(sub.X) == len(used) < len(X)
    assert sub.chunks.n_chunks == 3 and len(sub.origins) == len(np.unique(chunks.chunk_block[idx]))
    np.testing.assert_array_equal(sub.X.numpy(), X[used])
