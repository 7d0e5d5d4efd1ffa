"""The continuous field of a map: the cell centres' values interpolated between them.

A map stores one fused (mean, variance) per cell, at the centres ``(ijk + ½)·resolution``.
:func:`field` interpolates them at any point, across block borders exactly as inside a
block (the stencil reads the neighbouring blocks' cells; an absent block holds the prior,
mean 0 and variance k(x, x), as :meth:`GPMap.predict <gpmap3d.GPMap.predict>` returns):

- ``"cubic"`` (default): tricubic Catmull-Rom on the 4×4×4 surrounding centres. It
  passes through the cell values and its gradient is continuous everywhere (C¹).
- ``"linear"``: trilinear on the 2×2×2 surrounding centres: continuous values, a
  gradient that is continuous inside each cube of centres and jumps across their faces.

The variance is always interpolated trilinearly (non-negative weights, so it stays between
its corners' values). :class:`FieldGrid` holds the cell values of a set of blocks with a
block lookup table; :mod:`gpmap3d.raycast` marches rays through one.
"""

from __future__ import annotations

import numpy as np

from . import blocks as _blocks
from ._validation import as_points, check_choice
from .types import FieldSample

__all__ = ["INTERPOLATIONS", "FieldGrid", "field", "stencil_weights"]

#: The interpolation schemes of :func:`field`.
INTERPOLATIONS = ("cubic", "linear")
#: Largest dense block lookup table, entries; larger block spans use a sorted search.
_DENSE_LUT = 1 << 24
#: Points per batch of :func:`field` (bounds the stencil arrays to tens of MB).
_BATCH = 1 << 15


def stencil_weights(t: np.ndarray, interpolation: str) -> tuple[np.ndarray, np.ndarray, int]:
    """Weights of an interpolation stencil along one axis, and their derivatives.

    Parameters
    ----------
    t : (N,) float
        Position between the stencil's centres ``0`` and ``1``, in cells, in [0, 1).
    interpolation : {"cubic", "linear"}

    Returns
    -------
    w, dw : (N, n) float64
        Weights of the centres ``first, ..., first + n - 1`` and their derivatives per cell.
    first : int
        Offset of the first centre: -1 (cubic, 4 centres) or 0 (linear, 2 centres).
    """
    if interpolation == "linear":
        return np.stack([1.0 - t, t], 1), np.stack([-np.ones_like(t), np.ones_like(t)], 1), 0
    t2, t3 = t * t, t * t * t
    w = 0.5 * np.stack([-t3 + 2 * t2 - t, 3 * t3 - 5 * t2 + 2, -3 * t3 + 4 * t2 + t, t3 - t2], 1)
    dw = 0.5 * np.stack(
        [-3 * t2 + 4 * t - 1, 9 * t2 - 10 * t, -9 * t2 + 8 * t + 1, 3 * t2 - 2 * t], 1
    )
    return w, dw, -1


class FieldGrid:
    """Cell values of some blocks of a map, addressable by cell index.

    Parameters
    ----------
    grid : BlockGrid
    keys : (K, 3) int64
        Block keys.
    mean, var : (K, m³) float arrays
        Cell values of each block, C order inside the block (:mod:`gpmap3d.blocks`).
    prior_var : float
        Variance of a cell of an absent block (its mean is 0).

    Notes
    -----
    Row ``K`` of :attr:`mean` and :attr:`var` is an extra block at the prior: absent
    blocks (and points outside the lookup table) map to it, so every stencil gathers
    without a branch.
    """

    def __init__(self, grid, keys, mean, var, prior_var: float) -> None:
        self.grid = grid
        self.m = grid.m
        keys = np.asarray(keys, dtype=np.int64).reshape(-1, 3)
        n3 = self.m**3
        self.keys = keys
        self.prior_var = float(prior_var)
        self.mean = np.concatenate([np.asarray(mean, np.float64).reshape(-1), np.zeros(n3)])
        self.var = np.concatenate(
            [np.asarray(var, np.float64).reshape(-1), np.full(n3, self.prior_var)]
        )
        self.absent = len(keys)
        lo = keys.min(axis=0) if len(keys) else np.zeros(3, np.int64)
        span = (keys.max(axis=0) - lo + 1) if len(keys) else np.ones(3, np.int64)
        self.lo, self.span = lo, span
        if int(np.prod(span + 1)) <= _DENSE_LUT:
            # One extra layer per axis holds the absent row: out-of-range keys go there.
            lut = np.full(tuple(span + 1), self.absent, dtype=np.int64)
            rel = keys - lo
            lut[rel[:, 0], rel[:, 1], rel[:, 2]] = np.arange(len(keys))
            self._lut = lut.reshape(-1)
            self._sorted = None
        else:
            self._lut = None
            codes = _blocks.encode(keys)
            self._perm = np.argsort(codes)
            self._sorted = codes[self._perm]

    @classmethod
    def of_map(cls, m, rows: np.ndarray | None = None) -> FieldGrid:
        """The blocks ``rows`` (all if None) of map ``m`` (a :class:`~gpmap3d.GPMap`)."""
        bm = m._blocks
        rows = np.arange(len(bm)) if rows is None else np.asarray(rows, dtype=np.int64)
        keys = _blocks.decode(bm.codes[rows])
        if len(rows):
            mean, var = bm.state.mean_var(rows)
            mean, var = mean.cpu().numpy(), var.cpu().numpy()
        else:
            mean = var = np.zeros((0, m.grid.cells_per_block))
        return cls(m.grid, keys, mean, var, m.prior_variance)

    @classmethod
    def around(cls, m, xyz: np.ndarray, interpolation: str = "cubic") -> FieldGrid:
        """The blocks of map ``m`` that the stencils of points ``xyz (N, 3)`` read."""
        bm, g = m._blocks, m.grid
        if not len(bm) or not len(xyz):
            return cls.of_map(m, np.zeros(0, np.int64))
        first, n = (-1, 4) if interpolation == "cubic" else (0, 2)
        base = np.floor(xyz / g.resolution - 0.5).astype(np.int64)
        lo = np.floor_divide(base + first, g.m)
        hi = np.floor_divide(base + first + n - 1, g.m)
        keys = np.concatenate([np.where(np.array(c, bool), hi, lo) for c in np.ndindex(2, 2, 2)])
        codes = np.unique(_blocks.encode(keys[_blocks.in_range(keys)]))
        rows = bm.index.lookup(codes)
        return cls.of_map(m, np.unique(rows[rows >= 0]))

    # ------------------------------------------------------------------ addressing
    def block_rows(self, kx: np.ndarray, ky: np.ndarray, kz: np.ndarray) -> np.ndarray:
        """Rows of blocks ``(kx, ky, kz)`` (broadcast int64 arrays); :attr:`absent` if absent."""
        if self._lut is not None:
            s = self.span
            rx, ry, rz = kx - self.lo[0], ky - self.lo[1], kz - self.lo[2]
            rx = np.where((rx < 0) | (rx >= s[0]), s[0], rx)
            ry = np.where((ry < 0) | (ry >= s[1]), s[1], ry)
            rz = np.where((rz < 0) | (rz >= s[2]), s[2], rz)
            return self._lut[(rx * (s[1] + 1) + ry) * (s[2] + 1) + rz]
        kx, ky, kz = np.broadcast_arrays(kx, ky, kz)
        keys = np.stack([kx.ravel(), ky.ravel(), kz.ravel()], 1)
        ok = _blocks.in_range(keys)
        codes = np.full(len(keys), -1, dtype=np.int64)
        codes[ok] = _blocks.encode(keys[ok])
        if len(self._sorted) == 0:
            return np.full(kx.shape, self.absent, dtype=np.int64)
        pos = np.minimum(np.searchsorted(self._sorted, codes), len(self._sorted) - 1)
        rows = np.where(self._sorted[pos] == codes, self._perm[pos], self.absent)
        return rows.reshape(kx.shape)

    def stencil(self, base: np.ndarray, first: int, n: int) -> np.ndarray:
        """Flat indices (N, n, n, n) into :attr:`mean` / :attr:`var` of the cells
        ``base + first + (a, b, c)``, ``0 <= a, b, c < n``, for base cells ``(N, 3)``."""
        m = self.m
        ax = base[:, :, None] + (first + np.arange(n))  # (N, 3, n) cell index per axis
        key = np.floor_divide(ax, m)
        loc = ax - key * m
        kx, ky, kz = key[:, 0, :, None, None], key[:, 1, None, :, None], key[:, 2, None, None, :]
        rows = self.block_rows(kx, ky, kz)
        local = (loc[:, 0, :, None, None] * m + loc[:, 1, None, :, None]) * m
        return rows * m**3 + local + loc[:, 2, None, None, :]

    def cell_values(self, ijk: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Mean and variance (N,) of cells ``ijk (N, 3)`` (the prior where absent)."""
        flat = self.stencil(np.asarray(ijk, dtype=np.int64), 0, 1).reshape(-1)
        return self.mean[flat], self.var[flat]

    # ------------------------------------------------------------------ interpolation
    def trilinear(self, xyz: np.ndarray, values: np.ndarray) -> np.ndarray:
        """Trilinear interpolation (N,) at ``xyz (N, 3)`` of per-cell ``values`` (shaped
        like :attr:`mean`); a NaN corner gives NaN (how ray casts mark unknown cells)."""
        u = xyz / self.grid.resolution - 0.5
        base = np.floor(u).astype(np.int64)
        t = u - base
        w = [np.stack([1.0 - t[:, a], t[:, a]], 1) for a in range(3)]
        return _contract(values[self.stencil(base, 0, 2)], w)

    def sample(self, xyz: np.ndarray, interpolation: str = "cubic") -> FieldSample:
        """The interpolated field at points ``xyz (N, 3)`` (``observed`` left all True:
        :func:`field` sets it from the map's threshold)."""
        out = [self._sample(xyz[i : i + _BATCH], interpolation) for i in range(0, len(xyz), _BATCH)]
        if not out:
            return FieldSample(np.zeros(0), np.zeros(0), np.zeros((0, 3)), np.zeros(0, bool))
        return FieldSample(*(np.concatenate(parts) for parts in zip(*out, strict=True)))

    def _sample(self, xyz: np.ndarray, interpolation: str) -> FieldSample:
        res = self.grid.resolution
        u = xyz / res - 0.5  # position in cell-centre units
        base = np.floor(u).astype(np.int64)
        t = u - base
        # Variance: trilinear, so that it stays within its corners' range.
        wl = [stencil_weights(t[:, a], "linear")[0] for a in range(3)]
        var = _contract(self.var[self.stencil(base, 0, 2)], wl)
        if interpolation == "linear":
            ws, dws = zip(*(stencil_weights(t[:, a], "linear")[:2] for a in range(3)), strict=True)
            values = self.mean[self.stencil(base, 0, 2)]
        else:
            ws, dws = zip(*(stencil_weights(t[:, a], "cubic")[:2] for a in range(3)), strict=True)
            values = self.mean[self.stencil(base, -1, 4)]
        mean = _contract(values, ws)
        grad = np.stack(
            [_contract(values, [dws[a] if b == a else ws[b] for b in range(3)]) for a in range(3)],
            axis=1,
        )
        return FieldSample(mean, var, grad / res, np.ones(len(xyz), dtype=bool))


def _contract(values: np.ndarray, w) -> np.ndarray:
    """``Σ_abc w[0][:, a] w[1][:, b] w[2][:, c] values[:, a, b, c]`` → (N,)."""
    r = np.einsum("nabc,nc->nab", values, w[2])
    r = np.einsum("nab,nb->na", r, w[1])
    return np.einsum("na,na->n", r, w[0])


def field(m, xyz, *, interpolation: str = "cubic") -> FieldSample:
    """The continuous field of map ``m`` at points ``xyz``.

    Parameters
    ----------
    m : GPMap
    xyz : array_like, (M, 3)
        Query points, metres.
    interpolation : {"cubic", "linear"}
        Tricubic Catmull-Rom (default; C¹, through the cell values) or trilinear.

    Returns
    -------
    FieldSample
        ``mean (M,)``, ``variance (M,)``, ``gradient (M, 3)`` and ``observed (M,)``
        (variance below :meth:`GPMap.unknown_variance <gpmap3d.GPMap.unknown_variance>`).
        At a cell centre the mean and variance equal the cell's (:meth:`GPMap.predict`).

    Raises
    ------
    InputError
        ``xyz`` not a finite (M, 3) array, or an unknown ``interpolation``.

    Examples
    --------
    >>> from gpmap3d import GPMap
    >>> from gpmap3d.datasets import synthetic
    >>> from gpmap3d.field import field
    >>> scene = synthetic.demo_scene()
    >>> m = GPMap(resolution=0.004, block_size=0.02)
    >>> m = m.update(*synthetic.scan(scene, origin=[0.3, 0.2, 0.25], n_rays=(24, 24)))
    >>> f = field(m, [[5.0, 5.0, 5.0]])   # or m.field(...): far away, the prior
    >>> float(f.mean[0]), f.gradient.tolist(), bool(f.observed[0])
    (0.0, [[0.0, 0.0, 0.0]], False)
    """
    interpolation = check_choice(interpolation, "interpolation", INTERPOLATIONS)
    xyz = as_points(xyz, "xyz", allow_empty=True)
    s = FieldGrid.around(m, xyz, interpolation).sample(xyz, interpolation)
    return s._replace(observed=s.variance < m.unknown_variance())
