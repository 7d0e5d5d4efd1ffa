"""The memory guard (issue 17 item 2): estimates before allocating, refusals that name them."""

import numpy as np
import pytest

from gpmap3d import GPMap, InputError, config, memory

from .conftest import BS, HP, RES


def test_constructor_refuses_a_grid_too_fine_before_allocating():
    # 10⁹ cells per block: the (1000, 1000, 1000) offsets alone are 24 GB.
    with pytest.raises(InputError, match=r"GPMap\(resolution=0.001, block_size=1\).*GiB.*limit"):
        GPMap(resolution=0.001, block_size=1.0)
    with config.override(max_memory=2**16), pytest.raises(InputError, match="max_memory"):
        GPMap(RES, BS, hyperparameters=HP)  # a normal map, under a 64 KiB limit


@pytest.mark.parametrize(
    ("rays", "message"),
    [
        (False, r"touching \d+ blocks .*GiB.*split the scan"),
        (True, r"ray evidence of a scan of 20000 rays .*GiB.*split the scan"),
    ],
)
def test_update_refuses_a_scan_spread_far_and_leaves_the_map_unchanged(small_scans, rays, message):
    """Rays hundreds of metres long at 2 mm cells: the blocks they touch, and (with the
    rays' evidence, counted first) the lattice cells they cross, are refused before any
    allocation."""
    m = GPMap(RES, BS, hyperparameters=HP, ray_evidence=rays)
    m.update(*small_scans[0])
    before = m._blocks.to_arrays()
    counts = None if m.evidence is None else m.evidence.table.counts.copy()
    rng = np.random.default_rng(0)
    far = rng.uniform(-500.0, 500.0, (20_000, 3))  # 20 k points over a kilometre
    with config.override(max_memory=512 * 2**20), pytest.raises(InputError, match=message):
        m.update(far, [0.0, 0.0, 0.0])
    assert m.n_updates == 1
    for k, v in m._blocks.to_arrays().items():
        np.testing.assert_array_equal(v, before[k])
    if counts is not None:
        np.testing.assert_array_equal(m.evidence.table.counts, counts)


@pytest.mark.parametrize("update", ["cell", "block"])
def test_update_estimate_bounds_the_state_it_allocates(update, small_scans):
    """The estimate is an upper bound of what an update adds to the map's state, and not
    absurdly so (within 50× for these small scans, whose fixed costs dominate)."""
    m = GPMap(RES, BS, hyperparameters=HP, update=update)
    m.update(*small_scans[0])
    grown = []
    for scan in small_scans[1:]:
        before = m.nbytes
        m.update(*scan)
        stats = m.last_update_
        est = memory.update_bytes(
            update,
            m.grid.cells_per_block,
            8,
            stats.n_blocks,
            config.settings.batch_bytes,
        )
        grown.append((m.nbytes - before, est))
    for real, est in grown:
        assert real <= est
    assert sum(e for _, e in grown) < 50 * max(1, sum(r for r, _ in grown)) + 2**27


def test_mesh_refused_over_the_limit(small_scans):
    m = GPMap(RES, BS, hyperparameters=HP)
    m.update(*small_scans[0])
    need = memory.mesh_bytes(m.n_blocks, m.grid.cells_per_block, 1)
    with config.override(max_memory=need - 1), pytest.raises(InputError, match="a mesh of"):
        m.mesh()
    with config.override(max_memory=None):
        assert len(m.mesh().faces)


def test_limit_follows_the_setting():
    assert memory.available_bytes() > 0
    with config.override(max_memory=12345):
        assert memory.limit() == 12345
    with config.override(max_memory=None):
        assert memory.limit() == pytest.approx(
            memory.DEFAULT_FRACTION * memory.available_bytes(), rel=0.2
        )
