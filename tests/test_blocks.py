import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from gpmap3d import InputError
from gpmap3d.blocks import (
    KEY_MAX,
    KEY_MIN,
    NEIGHBOURS,
    BlockGrid,
    BlockIndex,
    decode,
    encode,
    extended_members,
    make_chunks,
)

keys_strategy = arrays(
    np.int64, st.tuples(st.integers(1, 40), st.just(3)), elements=st.integers(KEY_MIN, KEY_MAX)
)


@given(keys_strategy)
def test_encode_decode_roundtrip(keys):
    np.testing.assert_array_equal(decode(encode(keys)), keys)


@given(keys_strategy)
def test_codes_are_distinct_for_distinct_keys(keys):
    uniq_keys = np.unique(keys, axis=0)
    assert len(np.unique(encode(uniq_keys))) == len(uniq_keys)


def test_encode_rejects_out_of_range():
    with pytest.raises(InputError, match="outside the supported range"):
        encode(np.array([[KEY_MAX + 1, 0, 0]]))


def test_grid_validation():
    with pytest.raises(InputError, match="whole multiple"):
        BlockGrid(0.002, 0.021)
    with pytest.raises(InputError, match="resolution"):
        BlockGrid(0.0, 0.02)
    with pytest.raises(InputError, match="block_size"):
        BlockGrid(0.002, -0.02)
    g = BlockGrid(0.002, 0.02)
    assert g.m == 10 and g.cells_per_block == 1000


def test_cells_blocks_and_local_index():
    g = BlockGrid(0.25, 1.0)  # m = 4
    xyz = np.array([[0.1, 0.1, 0.1], [-0.1, 0.3, 0.99], [1.3, -2.6, 0.5]])
    cells = g.cells_of(xyz)
    np.testing.assert_array_equal(cells, [[0, 0, 0], [-1, 1, 3], [5, -11, 2]])
    np.testing.assert_array_equal(g.blocks_of_cells(cells), np.floor(xyz / 1.0))
    local = g.local_index(cells)
    centres = g.cell_centres(g.blocks_of_cells(cells))
    # The local index points at the cell centre nearest each point.
    got = centres[np.arange(3), local]
    assert np.all(np.abs(got - xyz) <= 0.125 + 1e-12)
    np.testing.assert_allclose(got, (cells + 0.5) * 0.25)


def test_extended_members_brute_force(rng):
    pb = rng.integers(-3, 3, (50, 3))
    codes, idx = extended_members(pb)
    pairs = set(zip(codes.tolist(), idx.tolist(), strict=True))
    for target in np.unique(pb[:, None, :] - NEIGHBOURS[None], axis=0).reshape(-1, 3)[:40]:
        members = np.flatnonzero(np.all(np.abs(pb - target) <= 1, axis=1))
        code = int(encode(target[None])[0])
        assert {i for c, i in pairs if c == code} == set(members.tolist())


@given(st.integers(1, 500), st.integers(1, 120), st.integers(0, 2**32 - 1))
@settings(max_examples=40, deadline=None)
def test_chunks_partition_each_block(n, cap, seed):
    rng = np.random.default_rng(seed)
    groups = rng.integers(0, 4, n)
    points = np.arange(n)
    ch = make_chunks(groups, points, cap, rng)
    assert ch.sizes.max() <= cap
    for b, code in enumerate(ch.block_codes):
        mine = ch.chunk_block == b
        members = ch.members[mine]
        got = np.sort(members[members >= 0])
        np.testing.assert_array_equal(got, np.sort(points[groups == code]))
        sizes = ch.sizes[mine]
        assert sizes.max() - sizes.min() <= 1  # balanced
        assert mine.sum() == -(-len(got) // cap)
    assert np.all((ch.members >= 0).sum(1) == ch.sizes)


def test_chunks_none_cap_and_seed_reproducibility():
    groups = np.repeat([3, 7], [250, 40])
    a = make_chunks(groups, np.arange(290), None, np.random.default_rng(1))
    assert a.n_chunks == 2 and sorted(a.sizes.tolist()) == [40, 250]
    b1 = make_chunks(groups, np.arange(290), 100, np.random.default_rng(5))
    b2 = make_chunks(groups, np.arange(290), 100, np.random.default_rng(5))
    np.testing.assert_array_equal(b1.members, b2.members)
    with pytest.raises(InputError, match="max_points_per_gp"):
        make_chunks(groups, np.arange(290), 0, np.random.default_rng(1))


def test_block_index_lookup_and_insert():
    idx = BlockIndex()
    assert idx.lookup(np.array([5]))[0] == -1
    rows, n_new = idx.insert(np.array([30, 10, 20]))
    assert n_new == 3 and rows.tolist() == [0, 1, 2]
    rows, n_new = idx.insert(np.array([20, 40, 10]))
    assert n_new == 1 and rows.tolist() == [2, 3, 1]
    assert idx.lookup(np.array([40, 30, 11])).tolist() == [3, 0, -1]
