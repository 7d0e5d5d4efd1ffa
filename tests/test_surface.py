import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st

from gpmap3d.blocks import BlockGrid
from gpmap3d.surface import _unique_rows, marching_cubes_blocks


def sphere_field(grid, centre, radius, pad=1):
    lo = np.floor((centre - radius) / grid.block_size).astype(int) - pad
    hi = np.floor((centre + radius) / grid.block_size).astype(int) + pad
    r = [np.arange(a, b + 1) for a, b in zip(lo, hi, strict=True)]
    keys = np.stack(np.meshgrid(*r, indexing="ij"), -1).reshape(-1, 3)
    xyz = grid.cell_centres(keys)
    mean = radius - np.linalg.norm(xyz - centre, axis=-1)  # inside positive
    var = 1e-6 + 1e-3 * xyz[..., 0] ** 2  # a smooth variance field to interpolate
    return keys, mean, var


@pytest.mark.parametrize("tile", [1, 2, 16])
def test_sphere_mesh_is_closed_accurate_and_outward(tile):
    grid = BlockGrid(0.01, 0.05)
    c, r = np.array([0.013, -0.021, 0.007]), 0.12
    keys, mean, var = sphere_field(grid, c, r)
    v, f, vv = marching_cubes_blocks(grid, keys, mean, var, tile_blocks=tile)
    dist = np.abs(np.linalg.norm(v - c, axis=1) - r)
    assert dist.max() < 0.02 * grid.resolution  # MC on a (nearly) linear field
    mesh = trimesh.Trimesh(v, f, process=False)
    assert mesh.is_watertight, "cracks at block or tile borders"
    assert mesh.volume == pytest.approx(4 / 3 * np.pi * r**3, rel=0.01)  # positive: outward faces
    # Linear interpolation of a quadratic: error below h²/4 · 1e-3 on each edge.
    np.testing.assert_allclose(vv, 1e-6 + 1e-3 * v[:, 0] ** 2, rtol=0, atol=3e-8)


def test_tiling_does_not_change_the_mesh():
    grid = BlockGrid(0.01, 0.05)
    keys, mean, var = sphere_field(grid, np.array([0.0, 0.0, 0.0]), 0.11)
    a = marching_cubes_blocks(grid, keys, mean, var, tile_blocks=1)
    b = marching_cubes_blocks(grid, keys, mean, var, tile_blocks=16)
    assert len(a.vertices) == len(b.vertices) and len(a.faces) == len(b.faces)
    # Marching cubes works in float32 tile coordinates: equal to ~1e-6 of a cell.
    np.testing.assert_allclose(np.sort(a.vertices, axis=0), np.sort(b.vertices, axis=0), atol=1e-7)


def test_missing_blocks_and_variance_mask_end_the_surface():
    grid = BlockGrid(0.01, 0.05)
    c, r = np.zeros(3), 0.11
    keys, mean, var = sphere_field(grid, c, r)
    keep = keys[:, 0] < 0  # only half of the blocks were predicted
    v, f, _ = marching_cubes_blocks(grid, keys[keep], mean[keep], var[keep])
    assert len(f) > 0 and v[:, 0].max() <= 0.0 + 1e-12
    assert not trimesh.Trimesh(v, f, process=False).is_watertight
    var2 = var.copy()
    xyz = grid.cell_centres(keys)
    var2[xyz[..., 2] > 0.05] = 1.0
    v, f, vv = marching_cubes_blocks(grid, keys, mean, var2, variance_threshold=0.5)
    assert v[:, 2].max() <= 0.05 + 1e-9 and vv.max() < 0.5


def test_no_surface_gives_empty_mesh():
    grid = BlockGrid(0.01, 0.05)
    keys = np.array([[0, 0, 0], [1, 0, 0]])
    v, f, vv = marching_cubes_blocks(grid, keys, -np.ones((2, 125)), np.ones((2, 125)))
    assert v.shape == (0, 3) and f.shape == (0, 3) and vv.shape == (0,)
    v, f, vv = marching_cubes_blocks(
        grid, np.zeros((0, 3), int), np.zeros((0, 125)), np.zeros((0, 125))
    )
    assert len(v) == 0


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.tuples(*[st.integers(-3, 3)] * 3), min_size=1, max_size=40).map(
        lambda rows: np.array(rows, dtype=np.int64) * 2**40 + 7
    )
)
def test_unique_rows_matches_numpy_unique(q):
    """The vertex merge's lexsort gives np.unique's first indices and inverse exactly."""
    _, first, inverse = np.unique(q, axis=0, return_index=True, return_inverse=True)
    got_first, got_inverse = _unique_rows(q)
    np.testing.assert_array_equal(got_first, first)
    np.testing.assert_array_equal(got_inverse, inverse.reshape(-1))
