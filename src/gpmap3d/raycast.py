"""Vectorised ray casts through a map: the first crossing of the surface in observed space.

The surface is the zero level set of the trilinear field (:mod:`gpmap3d.field`; the
field that marching cubes contours). A ray is cast in three stages, all vectorised over
rays:

1. **Blocks.** A 3-D DDA (Amanatides & Woo 1987) walks each ray through the map's
   blocks. A block is a *candidate* when its cells and its 26 neighbours' cells (the ones
   its trilinear stencils read) hold both signs among valid cells: cells whose variance is
   at most the threshold (by default :meth:`GPMap.surface_variance
   <gpmap3d.GPMap.surface_variance>`, where the mesh ends) and one of its cubes lies
   within a cube of a *crossing cube* (8 valid corners of both signs). Every other block
   is skipped: no crossing between valid samples can lie in it.
2. **Samples.** In a candidate block the ray is sampled every ``step`` (default and at
   most one cell) inside the box of the block's cubes that lie within one cube of a
   crossing cube, and one step past it. A sample is
   valid when all 8 corners of its trilinear stencil are valid (the mesh's rule for a
   cube); the first pair of consecutive valid samples of opposite sign (0 counts as
   inside) whose first sample is near a crossing cube brackets the hit; a pair with an
   unobserved end is looked at in ``_SUBSTEPS`` sub-steps, as the band of valid cubes
   around a surface can be thinner than a step. Unobserved space is never a hit, and the
   march goes on through it.
3. **Refinement.** Bisection on the trilinear mean, then false-position steps.

The normal ``-∇μ / |∇μ|`` (pointing out of the surface) and the variance at the hit are
trilinear by default, or tricubic (:func:`gpmap3d.field.field`). A crossing that two
sign changes leave within one ``step`` (a sliver thinner than the step) can be missed;
pass a smaller ``step`` for such scenes.

:class:`RayCaster` is a snapshot of the map: the candidate blocks with a one-cell halo,
float32 (12 bytes per padded cell), plus a float64 copy of every cell for the tricubic
option; ``cast_ray`` builds one per call. Rays are cast in chunks on
:func:`gpmap3d.threads.ordered`'s threads (``gpmap3d.config.settings.threads``).
"""

from __future__ import annotations

import numpy as np

from . import threads
from ._validation import (
    as_origins,
    as_points,
    check_choice,
    check_positive,
    check_variance_threshold,
)
from .blocks import NEIGHBOURS
from .exceptions import InputError
from .field import INTERPOLATIONS, FieldGrid
from .types import RayHits

__all__ = ["RayCaster", "cast_ray"]

#: Bisection steps of the refinement (the bracket shrinks to 1/32 of a step).
_BISECTIONS = 5
#: False-position steps after the bisection.
_SECANTS = 3
#: Samples per step where a step has an unobserved end (the valid band can be thin).
_SUBSTEPS = 8
#: Rays per work item (items run on :func:`gpmap3d.threads.ordered`'s threads).
_CHUNK = 16384
#: Blocks per step of the build of a caster's padded arrays (bounds its temporaries).
_BUILD_BLOCKS = 256


def _ranges(max_range, n: int) -> np.ndarray:
    if max_range is None:
        return np.full(n, np.inf)
    arr = np.asarray(max_range, dtype=np.float64) if not np.isscalar(max_range) else None
    if arr is None or arr.ndim == 0:
        return np.full(n, check_positive(max_range, "max_range"))
    if arr.shape != (n,):
        raise InputError(f"`max_range` must be a number or have shape ({n},), got {arr.shape}")
    if not (np.isfinite(arr).all() and (arr > 0).all()):
        raise InputError("`max_range` must hold finite positive numbers")
    return arr


def _candidates(G: FieldGrid, valid_mean: np.ndarray) -> np.ndarray:
    """(K + 1,) bool: blocks whose stencils can read valid cells of both signs."""
    v = valid_mean.reshape(-1, G.m**3)
    ok = np.isfinite(v)
    neg = (ok & (v < 0)).any(axis=1)
    pos = (ok & (v >= 0)).any(axis=1)
    near_neg = np.zeros(len(v), dtype=bool)
    near_pos = np.zeros(len(v), dtype=bool)
    for o in NEIGHBOURS:
        k = G.keys + o
        rows = G.block_rows(k[:, 0], k[:, 1], k[:, 2])
        near_neg[:-1] |= neg[rows]
        near_pos[:-1] |= pos[rows]
    return near_neg & near_pos


class _Padded:
    """The candidate blocks' cells with a one-cell halo from their neighbours, so that a
    trilinear stencil of any point of a block reads one array: ``valid`` (the mean, NaN
    where unobserved), ``mean`` and ``var``, float32, each (Kc·(m+2)³,) (12 bytes per
    padded cell), and ``near`` (Kc·(m+1)³,) bool: whether a crossing cube (8 valid corners
    of both signs) lies within one cube of each cube (by its lower corner, −1 … m−1).
    Built ``_BUILD_BLOCKS`` blocks at a time."""

    def __init__(self, G: FieldGrid, valid_mean: np.ndarray, rows: np.ndarray) -> None:
        m = G.m
        self.m, self.m2 = m, m + 2
        self.pid = np.full(len(G.keys) + 1, -1, dtype=np.int64)
        self.pid[rows] = np.arange(len(rows))
        self.origin = G.keys[rows] * G.grid.block_size
        shape = (len(rows), (m + 2) ** 3)
        self.valid = np.empty(shape, np.float32)
        self.mean = np.empty(shape, np.float32)
        self.var = np.empty(shape, np.float32)
        near = np.empty((len(rows), m + 1, m + 1, m + 1), dtype=bool)
        for a in range(0, len(rows), _BUILD_BLOCKS):
            c = slice(a, a + _BUILD_BLOCKS)
            flat = G.stencil(G.keys[rows[c]] * m - 2, 0, m + 4)  # cells −2 … m+1
            v2 = valid_mean[flat]
            inner = flat[:, 1:-1, 1:-1, 1:-1].reshape(len(flat), -1)
            self.valid[c] = valid_mean[inner]
            self.mean[c] = G.mean[inner]
            self.var[c] = G.var[inner]
            # Crossing cubes by lower corner −2 … m, then dilated by one cube each way.
            n = m + 3
            lo = np.full((len(flat), n, n, n), np.inf)
            hi = np.full((len(flat), n, n, n), -np.inf)
            for dx, dy, dz in np.ndindex(2, 2, 2):
                corner = v2[:, dx : dx + n, dy : dy + n, dz : dz + n]
                lo = np.minimum(lo, corner)  # NaN propagates: a cube with an invalid corner
                hi = np.maximum(hi, corner)
            crossing = (lo < 0) & (hi >= 0)
            near[c] = False
            for dx, dy, dz in np.ndindex(3, 3, 3):
                near[c] |= crossing[:, dx : dx + m + 1, dy : dy + m + 1, dz : dz + m + 1]
        self.valid, self.mean, self.var = (a.reshape(-1) for a in (self.valid, self.mean, self.var))
        self.near = near.reshape(-1)
        # The box of each block's near cubes: a crossing lies in it (a cube with lower
        # corner b holds the points b + ½ … b + 1½ cells from the block's corner).
        res = G.grid.resolution
        self.box_lo = np.zeros((len(rows), 3))
        self.box_hi = np.full((len(rows), 3), -1.0)  # empty where a block has none
        has = near.reshape(len(rows), -1).any(axis=1)
        self.pid[rows[~has]] = -1  # no crossing cube near: the march skips the block
        self.rows = rows[has]
        for a in range(3):
            other = tuple(b for b in (1, 2, 3) if b != a + 1)
            line = near.any(axis=other)[has]  # (Kh, m + 1)
            first = np.argmax(line, axis=1)
            last = m - np.argmax(line[:, ::-1], axis=1)
            self.box_lo[has, a] = (first - 1 + 0.5) * res
            self.box_hi[has, a] = (last - 1 + 1.5) * res
        self.box_lo += self.origin
        self.box_hi += self.origin

    def locate(self, pid: np.ndarray, xyz: np.ndarray, res: float):
        """Lower corner (N, 3) (−1 … m−1) and fractions (N, 3) of points in their blocks."""
        u = (xyz - self.origin[pid]) / res - 0.5
        base = np.clip(np.floor(u), -1, self.m - 1)
        return base.astype(np.int64), np.clip(u - base, 0.0, 1.0)

    def near_crossing(self, pid: np.ndarray, base: np.ndarray) -> np.ndarray:
        m1 = self.m + 1
        b = base + 1
        return self.near[((pid * m1 + b[:, 0]) * m1 + b[:, 1]) * m1 + b[:, 2]]

    def trilinear(self, values, pid, base, t, gradient: bool = False):
        """Trilinear interpolation (N,) of ``values`` (one of the padded arrays) at cubes
        ``base`` with fractions ``t`` (:meth:`locate`), and, if asked, its gradient per
        cell (N, 3)."""
        m2 = self.m2
        b = base + 1
        i0 = ((pid * m2 + b[:, 0]) * m2 + b[:, 1]) * m2 + b[:, 2]
        off = np.array([0, 1, m2, m2 + 1, m2 * m2, m2 * m2 + 1, m2 * m2 + m2, m2 * m2 + m2 + 1])
        c = values[i0[:, None] + off].reshape(-1, 2, 2, 2).astype(np.float64)  # [x, y, z]
        tx, ty, tz = t[:, 0], t[:, 1, None], t[:, 2, None, None]
        cz = c[..., 0] + (c[..., 1] - c[..., 0]) * tz  # (N, 2, 2): [x, y]
        cyz = cz[..., 0] + (cz[..., 1] - cz[..., 0]) * ty  # (N, 2): [x]
        v = cyz[:, 0] + (cyz[:, 1] - cyz[:, 0]) * tx
        if not gradient:
            return v
        gx = cyz[:, 1] - cyz[:, 0]
        dy = cz[..., 1] - cz[..., 0]  # (N, 2): d/dy at x = 0, 1
        gy = dy[:, 0] + (dy[:, 1] - dy[:, 0]) * tx
        dz = c[..., 1] - c[..., 0]  # (N, 2, 2): d/dz at [x, y]
        dzy = dz[..., 0] + (dz[..., 1] - dz[..., 0]) * ty
        gz = dzy[:, 0] + (dzy[:, 1] - dzy[:, 0]) * tx
        return v, np.stack([gx, gy, gz], axis=1)


def _first_crossings(P: _Padded, res, pid, o, d, ta, tb, step):
    """First bracketing pair of samples on segments ``[ta, tb]`` of rays ``o + t d``,
    each in its block ``pid``. Returns (found (S,) bool, t0 (S,), t1 (S,))."""
    length = np.maximum(tb - ta, 0.0)
    n = (length // step).astype(np.int64) + 2  # samples per segment, both ends included
    start = np.cumsum(n) - n
    ray = np.repeat(np.arange(len(n)), n)
    s = np.minimum((np.arange(len(ray)) - start[ray]) * step, length[ray])
    # Sample positions in cell-centre units of their block: u0 + s · d / res.
    u0 = (o + ta[:, None] * d - P.origin[pid]) / res - 0.5
    u = u0[ray] + s[:, None] * (d / res)[ray]
    base = np.floor(u)
    np.clip(base, -1, P.m - 1, out=base)
    base = base.astype(np.int64)
    p = pid[ray]
    # Only a pair whose first sample lies within a cube of a crossing cube can bracket one.
    k = np.flatnonzero(P.near_crossing(p, base)[:-1] & (ray[:-1] == ray[1:]))
    found = np.zeros(len(n), dtype=bool)
    t0 = np.zeros(len(n))
    t1 = np.zeros(len(n))
    if not len(k):
        return found, t0, t1
    frac = lambda i: np.clip(u[i] - base[i], 0.0, 1.0)  # noqa: E731
    v0 = P.trilinear(P.valid, p[k], base[k], frac(k))
    v1 = P.trilinear(P.valid, p[k + 1], base[k + 1], frac(k + 1))
    ok0, ok1 = np.isfinite(v0), np.isfinite(v1)
    cross = ok0 & ok1 & ((v0 >= 0) != (v1 >= 0))
    s0, s1 = s[k], s[k + 1]
    # The band of valid cubes around a surface can be thinner than a step: where a pair
    # has an unobserved end, look at SUBSTEPS - 1 samples between its ends.
    q = np.flatnonzero(~(ok0 & ok1))
    if len(q):
        f = np.arange(_SUBSTEPS + 1) / _SUBSTEPS  # (J,)
        du = u[k[q] + 1] - u[k[q]]
        us = (u[k[q], None, :] + f[None, 1:-1, None] * du[:, None, :]).reshape(-1, 3)
        bs = np.clip(np.floor(us), -1, P.m - 1)
        vs = P.trilinear(
            P.valid, np.repeat(p[k[q]], _SUBSTEPS - 1), bs.astype(np.int64), np.clip(us - bs, 0, 1)
        ).reshape(len(q), -1)
        v = np.column_stack([v0[q], vs, v1[q]])  # (Q, J + 1)
        c = np.isfinite(v[:, :-1]) & np.isfinite(v[:, 1:]) & ((v[:, :-1] >= 0) != (v[:, 1:] >= 0))
        hit = c.any(axis=1)
        first = np.argmax(c, axis=1)[hit]
        qh = q[hit]
        width = s1[qh] - s0[qh]
        s0[qh], s1[qh] = s0[qh] + f[first] * width, s0[qh] + f[first + 1] * width
        cross[qh] = True
    j = np.flatnonzero(cross)
    if len(j):
        rays, first = np.unique(ray[k[j]], return_index=True)
        found[rays] = True
        t0[rays] = ta[rays] + s0[j[first]]
        t1[rays] = ta[rays] + s1[j[first]]
    return found, t0, t1


def _refine(P: _Padded, res, pid, o, d, t0, t1) -> np.ndarray:
    """The zero of the trilinear mean inside brackets ``[t0, t1]`` of rays ``o + t d``:
    bisection, then false-position steps (the mean is nearly linear in the bracket)."""

    def f(t):
        return P.trilinear(P.mean, pid, *P.locate(pid, o + t[:, None] * d, res))

    f0, f1 = f(t0), f(t1)
    for k in range(_BISECTIONS + _SECANTS):
        if k < _BISECTIONS:
            tm = 0.5 * (t0 + t1)
        else:
            denom = f0 - f1
            frac = np.where(denom != 0, f0 / np.where(denom != 0, denom, 1.0), 0.5)
            tm = t0 + np.clip(frac, 0.0, 1.0) * (t1 - t0)
        fm = f(tm)
        same = (fm >= 0) == (f0 >= 0)
        t0, f0 = np.where(same, tm, t0), np.where(same, fm, f0)
        t1, f1 = np.where(same, t1, tm), np.where(same, f1, fm)
    denom = f0 - f1
    frac = np.where(denom != 0, f0 / np.where(denom != 0, denom, 1.0), 0.5)
    return t0 + np.clip(frac, 0.0, 1.0) * (t1 - t0)


def _inverse(d: np.ndarray) -> np.ndarray:
    """1 / d, ±inf where a component is 0."""
    with np.errstate(divide="ignore"):
        return 1.0 / d


def _box_entry(o, inv, lo, hi, t_end):
    """Slab test: where rays ``o + t d`` (``inv = 1 / d``) enter and leave the boxes
    ``[lo, hi]``, within [0, t_end]."""
    with np.errstate(invalid="ignore"):
        a, b = (lo - o) * inv, (hi - o) * inv
    a = np.where(np.isnan(a), -np.inf, a)  # on the slab's plane, parallel to it
    b = np.where(np.isnan(b), np.inf, b)
    near, far = np.minimum(a, b), np.maximum(a, b)
    t_in = np.maximum(np.maximum(np.maximum(near[:, 0], near[:, 1]), near[:, 2]), 0.0)
    t_out = np.minimum(np.minimum(np.minimum(far[:, 0], far[:, 1]), far[:, 2]), t_end)
    return t_in, t_out


class RayCaster:
    """A snapshot of a map, ready to cast many batches of rays (:meth:`cast`).

    Building it reads every block of the map once (the cost of a few thousand rays);
    it does not follow later updates of the map: build a new one after them.

    Parameters
    ----------
    m : GPMap
    variance_threshold : float, "auto" or None
        Cells with a larger variance are unobserved and never hit. "auto" (default):
        :meth:`GPMap.surface_variance <gpmap3d.GPMap.surface_variance>`, where
        :meth:`GPMap.mesh <gpmap3d.GPMap.mesh>` ends; None: every predicted cell.
    """

    def __init__(self, m, variance_threshold: float | str | None = "auto") -> None:
        self.threshold = check_variance_threshold(variance_threshold, m.surface_variance())
        self.resolution, self.block_size = m.resolution, m.block_size
        G = FieldGrid.of_map(m)
        valid_mean = G.mean.copy()
        if self.threshold is not None:
            valid_mean[G.var > self.threshold] = np.nan
        valid_mean[G.absent * G.m**3 :] = np.nan  # absent blocks are never observed
        rows = np.flatnonzero(_candidates(G, valid_mean))
        self.grid_values = G
        self.padded = _Padded(G, valid_mean, rows) if len(rows) else None
        if self.padded is not None and not len(self.padded.rows):
            self.padded = None
        keys = G.keys[self.padded.rows] if self.padded is not None else None
        B = self.block_size
        self.box = None if keys is None else (keys.min(0) * B, (keys.max(0) + 1) * B)

    def cast(
        self,
        origins,
        directions,
        max_range=None,
        *,
        step: float | None = None,
        interpolation: str = "linear",
    ) -> RayHits:
        """Cast rays to the first crossing of the surface in observed space.

        Parameters
        ----------
        origins : array_like, (3,) or (R, 3)
            Ray origins, metres (one for all rays, or one per ray).
        directions : array_like, (R, 3)
            Ray directions (normalised here; a zero vector is an error).
        max_range : float or (R,) array, optional
            Longest distance searched along each ray, metres (default: no limit).
        step : float, optional
            Sampling step along a ray, metres, at most the resolution (the default).
        interpolation : {"linear", "cubic"}
            Interpolation of the normal and variance at the hit: trilinear (default, the
            field whose zero the hit is) or tricubic (:func:`gpmap3d.field.field`;
            smoother normals, dearer).

        Returns
        -------
        RayHits
            ``hit (R,)``, ``distance (R,)`` (inf: no hit), ``point (R, 3)``,
            ``normal (R, 3)`` (outward) and ``variance (R,)`` (NaN where no hit).

        Raises
        ------
        InputError
            Non-finite or wrongly shaped origins or directions, a zero direction, a
            non-positive ``max_range`` or ``step``, an unknown interpolation.
        """
        d = as_points(directions, "directions", allow_empty=True)
        n = len(d)
        o = as_origins(origins, n, "origins")
        norm = np.linalg.norm(d, axis=1)
        if (norm == 0).any():
            raise InputError(f"`directions` row {int(np.flatnonzero(norm == 0)[0])} is zero")
        d = d / norm[:, None]
        t_end = _ranges(max_range, n)
        step = self.resolution if step is None else check_positive(step, "step")
        if step > self.resolution:
            raise InputError(
                f"`step` ({step:g} m) must be at most the resolution ({self.resolution:g} m): "
                "a longer step could jump over a crossing"
            )
        interpolation = check_choice(interpolation, "interpolation", INTERPOLATIONS)
        hits = RayHits(
            np.zeros(n, bool), np.full(n, np.inf), *np.full((2, n, 3), np.nan), np.full(n, np.nan)
        )
        if not n or self.padded is None:
            return hits
        t_in, t_out = _box_entry(o, _inverse(d), *self.box, t_end)
        chunks = [slice(i, i + _CHUNK) for i in range(0, n, _CHUNK)]

        def work(c: slice):
            idx, dist, pid = _march(self, o[c], d[c], t_in[c], t_out[c], step)
            return idx + c.start, dist, pid

        parts = list(threads.ordered(work, chunks, min(threads.worker_count(), len(chunks))))
        idx, dist, pid = (np.concatenate(a) for a in zip(*parts, strict=True))
        if not len(idx):
            return hits
        point = o[idx] + dist[:, None] * d[idx]
        P = self.padded
        if interpolation == "linear":
            base, frac = P.locate(pid, point, self.resolution)
            grad = P.trilinear(P.mean, pid, base, frac, gradient=True)[1]
            var = P.trilinear(P.var, pid, base, frac)
        else:
            f = self.grid_values.sample(point, interpolation)
            grad, var = f.gradient, f.variance
        g = np.linalg.norm(grad, axis=1, keepdims=True)
        hits.hit[idx] = True
        hits.distance[idx] = dist
        hits.point[idx] = point
        hits.normal[idx] = np.where(g > 0, -grad / np.where(g > 0, g, 1.0), np.nan)
        hits.variance[idx] = var
        return hits


def cast_ray(
    m,
    origins,
    directions,
    max_range=None,
    *,
    variance_threshold: float | str | None = "auto",
    step: float | None = None,
    interpolation: str = "linear",
) -> RayHits:
    """Cast rays through map ``m`` to the first crossing of the surface in observed space:
    ``RayCaster(m, variance_threshold).cast(origins, directions, max_range, ...)``
    (:class:`RayCaster`; build one yourself to cast many batches through one map)."""
    caster = RayCaster(m, variance_threshold)
    return caster.cast(origins, directions, max_range, step=step, interpolation=interpolation)


def _march(caster: RayCaster, o, d, t_in, t_out, step):
    """Block DDA over rays with ``t_in < t_out``: (ray indices, hit distances, blocks)."""
    G, P = caster.grid_values, caster.padded
    B, res = caster.block_size, caster.resolution
    act = np.flatnonzero(t_in < t_out)
    o, d, t_cur, t_end = o[act], d[act], t_in[act], t_out[act]
    # Nudge into the block the ray enters, then set up the DDA. The state of each ray
    # is one row of F (floats) and of I (ints), so that dropping rays is two gathers.
    key = np.floor((o + (t_cur + 1e-9 * B)[:, None] * d) / B).astype(np.int64)
    sgn = np.sign(d).astype(np.int64)
    inv = _inverse(d)
    with np.errstate(invalid="ignore"):  # 0 · inf on an axis the ray does not move along
        t_max = np.where(d != 0, ((key + (sgn > 0)) * B - o) * inv, np.inf)
    F = np.column_stack([o, d, inv, t_max, B * np.abs(inv), t_cur, t_end, t_cur])
    I = np.column_stack([key, sgn])  # noqa: E741
    ORG, DIR, INV, TMAX, TDELTA, TCUR, TEND, TSTART = (
        slice(0, 3),
        slice(3, 6),
        slice(6, 9),
        slice(9, 12),
        slice(12, 15),
        15,
        16,
        17,
    )
    out_idx, out_t, out_pid = [], [], []
    while len(act):
        pid = P.pid[G.block_rows(I[:, 0], I[:, 1], I[:, 2])]
        tx, ty, tz = F[:, 9], F[:, 10], F[:, 11]  # t_max per axis
        t_exit = np.minimum(np.minimum(np.minimum(tx, ty), tz), F[:, TEND])
        sel = np.flatnonzero((pid >= 0) & (t_exit > F[:, TSTART]))
        done = np.zeros(len(act), dtype=bool)
        if len(sel):
            # Clip the segment to the block's box of near cubes, plus one step after it.
            q, Fs = pid[sel], F[sel]
            lo, hi = _box_entry(Fs[:, ORG], Fs[:, INV], P.box_lo[q], P.box_hi[q], t_exit[sel])
            ta = np.maximum(np.maximum(Fs[:, TCUR], Fs[:, TSTART]), lo)
            tb = np.minimum(hi + step, t_exit[sel])
            ok = np.flatnonzero(ta <= hi)
            sel, ta, tb, Fs = sel[ok], ta[ok], tb[ok], Fs[ok]
        if len(sel):
            o_s, d_s = Fs[:, ORG], Fs[:, DIR]
            found, t0, t1 = _first_crossings(P, res, pid[sel], o_s, d_s, ta, tb, step)
            if found.any():
                s = sel[found]
                out_idx.append(act[s])
                out_t.append(_refine(P, res, pid[s], o_s[found], d_s[found], t0[found], t1[found]))
                out_pid.append(pid[s])
                done[s] = True
        # Step every ray into its next block.
        axis = np.where((tx <= ty) & (tx <= tz), 0, np.where(ty <= tz, 1, 2))
        r = np.arange(len(act))
        F[:, TCUR] = F[r, TMAX.start + axis]
        I[r, axis] += I[r, 3 + axis]
        F[r, TMAX.start + axis] += F[r, TDELTA.start + axis]
        keep = np.flatnonzero(~done & (F[:, TCUR] < F[:, TEND]))
        act, F, I = act[keep], F[keep], I[keep]  # noqa: E741
    if not out_idx:
        return np.zeros(0, np.int64), np.zeros(0), np.zeros(0, np.int64)
    return np.concatenate(out_idx), np.concatenate(out_t), np.concatenate(out_pid)
