"""Paged storage of the BCM information state: paged rows and lower block triangles."""

import numpy as np
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from gpmap3d.storage import LowerTiles, PagedRows


def lower_blocks(M: np.ndarray, edges: list[int]) -> np.ndarray:
    """``M`` with its strict upper blocks set to 0."""
    out = M.copy()
    for i in range(len(edges) - 1):
        out[edges[i] : edges[i + 1], edges[i + 1] :] = 0.0
    return out


@settings(max_examples=25, deadline=None)
@given(n=st.integers(1, 23), pieces=st.integers(1, 6), k=st.integers(1, 9), seed=st.integers(0, 99))
def test_lower_tiles_hold_identity_plus_grams(n, pieces, k, seed):
    rng = np.random.default_rng(seed)
    t = LowerTiles(n, pieces, page=2, dtype=torch.float64, device="cpu")
    t.extend(3, diagonal=1.0)
    W1, W2 = rng.normal(size=(k, n)), rng.normal(size=(k + 1, n))
    t.add_gram_(1, torch.as_tensor(W1))
    t.add_gram_(1, torch.as_tensor(W2))
    got = t.gather(np.array([0, 1, 2])).numpy()
    want = np.eye(n) + W1.T @ W1 + W2.T @ W2
    np.testing.assert_allclose(got[1], lower_blocks(want, t.edges), rtol=1e-13, atol=1e-13)
    np.testing.assert_array_equal(got[0], np.eye(n))
    np.testing.assert_array_equal(got[2], np.eye(n))
    # the lower triangle is exact, whatever the tiling
    np.testing.assert_allclose(np.tril(got[1]), np.tril(want), rtol=1e-13, atol=1e-13)


def test_lower_tiles_set_gather_copy_round_trip(rng):
    n = 10
    t = LowerTiles(n, 4, page=3, dtype=torch.float64, device="cpu")
    t.extend(5)
    M = rng.normal(size=(2, n, n))
    t.set(np.array([4, 1]), torch.as_tensor(M))
    back = t.gather(np.array([4, 1])).numpy()
    for i in range(2):
        np.testing.assert_array_equal(back[i], lower_blocks(M[i], t.edges))
    u = LowerTiles(n, 4, page=3, dtype=torch.float64, device="cpu")
    u.extend(1)
    u.copy_row(0, t, 1)
    np.testing.assert_array_equal(u.gather(np.array([0])).numpy()[0], back[1])
    # full() writes the lower blocks only, into a caller's buffer
    buf = torch.full((n, n), 7.0, dtype=torch.float64)
    t.full(4, buf)
    np.testing.assert_array_equal(np.tril(buf.numpy()), np.tril(back[0]))


def test_lower_tiles_use_five_eighths_of_full_matrices():
    t = LowerTiles(1000, 4, page=8, dtype=torch.float64, device="cpu")
    t.extend(8)
    full = PagedRows((1000, 1000), 8, 0.0, dtype=torch.float64, device="cpu")
    full.extend(8)
    assert t.nbytes / full.nbytes == 10 / 16


def test_paged_rows_zero_and_filled_pages():
    z = PagedRows((3,), 2, 0.0, dtype=torch.float64, device="cpu")
    f = PagedRows((3,), 2, 2.5, dtype=torch.float64, device="cpu")
    for p in (z, f):
        p.extend(3)
        assert len(p) == 3 and len(p.pages) == 2
    assert not z.gather(np.arange(3)).any()
    assert (f.gather(np.arange(3)) == 2.5).all()
