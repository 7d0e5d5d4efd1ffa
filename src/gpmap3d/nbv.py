"""Next-best-view and next-best-touch: rank candidate measurements by the map's variance.

Both source papers motivate a GP map by what its variance lets a robot decide: where to
look next (Kim & Kim 2014) or touch next (the thesis's tactile exploration, GPIS).

**Views** (:func:`view_gain`). For each candidate depth camera, the pixels (one every
``stride``) are cast as rays through the current map (:class:`~gpmap3d.raycast.RayCaster`)
to the first likely surface: the first zero crossing of the mean among cells whose
variance is below ``variance_threshold`` (default :meth:`GPMap.unknown_variance
<gpmap3d.GPMap.unknown_variance>`: a surface the map has only partly seen still stops a
ray), or to ``max_range`` where they meet none (unknown space is never a hit). A ray that
hits counts the cells from ``before`` metres in front of its hit to ``behind`` past it
(default two cells each: a scan informs the cells around its hits, and this map learns
nothing of free space far from them); one that does not counts every cell from the camera
centre to ``max_range``. Both are sampled every cell and clipped to ``bounds`` when
given; the cells the samples fall in are counted once per view. A cell of variance
``v`` that one more scan observes gets, by the BCM update (Kim & Kim 2014, Eq. 13:
information adds, the prior's once),

    1/v' = 1/v + 1/v_s − 1/k₀,

with ``k₀`` the prior variance and ``v_s`` the variance one scan leaves at a cell
(``measurement_variance``; default the map's :meth:`surface_variance
<gpmap3d.GPMap.surface_variance>`, the level where its mesh shows a surface). The gain
of the view is the sum over its cells of the Gaussian entropy reduction ``½ ln(v / v')``
(``measure="entropy"``, nats, default) or of ``v − v'`` (``"variance"``, m²). A cell
never observed (the prior, ``v = k₀``) gains the most; a cell observed many times
almost nothing. With ``visibility=True`` (default) each cell's gain is weighted by the
probability that the ray reaches it, ``Π (1 − p_i)`` over the samples before it, with
``p_i`` the map's occupancy (PLSC; 0.5 where unknown): a ray stops counting soon after
it enters unknown space, as a real ray stops at the surface hidden there.

These defaults were chosen on the bunny (``benchmarks/bench_nbv.py``): against the
measured gain of each of 39 candidate views (the map's completeness after fusing it),
the Spearman correlation was 0.93 (after 3 views; 0.75 after 2); summing all cells from
the camera (the plain ray model) or restricting to the object's box gave −0.4 to −0.9,
because rays that miss the object, and the unseen inside of the object, then dominate;
the mesh's variance threshold ("auto") instead of the unknown one gave −0.04, and
``measure="variance"`` 0.72 to 0.86. The held-out duck confirms the choice (BENCHMARKS.md).

The default is a *refinement* gain: it ranks views by how uncertain the surfaces they
would meet are, and a ray into space the map has never reached counts only the few
cells by the camera (shared by all rays, so counted once). To *explore* unknown space
pass ``visibility=False`` (``gpmap3d nbv --explore``): every cell to the hit or
``max_range`` then counts in full, and a view into the unknown gains the most. E.g. for a
wall seen three times from the origin (1 cm cells, 64 × 48 pixels), a camera turned
away from it ranks first with ``visibility=False`` and last with the default; on the
bunny the exploration gain's correlation with the measured gain was −0.37.

Camera convention: that of :mod:`gpmap3d.sensors.depth` (OpenCV pinhole; pixel ``(u,
v)`` is column ``u``, row ``v``, at integer coordinates, ray ``K⁻¹ (u, v, 1)ᵀ``; x right,
y down, +z forward; poses camera-to-world), so a candidate's rays are those of the depth
image :meth:`GPMap.integrate_depth <gpmap3d.GPMap.integrate_depth>` would fuse there
(:func:`camera_rays`).

**Touches** (:func:`touch_gain`): the GPIS posterior variance of the signed distance at
each candidate point (the thesis touches where the implicit surface is least certain);
:func:`ranking` orders either gain.

:class:`ViewPlanning` and :class:`TouchPlanning` make these methods of
:class:`~gpmap3d.GPMap` and :class:`~gpmap3d.gpis.GPIS`.
"""

from __future__ import annotations

import numpy as np

from ._validation import check_choice, check_int, check_positive
from .exceptions import InputError
from .raycast import RayCaster
from .sensors.depth import check_intrinsics, check_pose

__all__ = [
    "MEASURES",
    "TouchPlanning",
    "ViewPlanning",
    "camera_rays",
    "cell_gain",
    "ranking",
    "touch_gain",
    "view_gain",
]

#: The gain measures of :func:`view_gain`.
MEASURES = ("variance", "entropy")
#: Ray samples per batch of views (bounds the temporaries to ~100 MB).
_BATCH_SAMPLES = 1 << 22
#: Largest occupancy used in the visibility product (keeps log(1 − p) finite).
_P_MAX = 1.0 - 1e-9


def _check_poses(poses) -> np.ndarray:
    try:
        T = np.asarray(poses, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(f"`poses` must be (P, 4, 4) camera-to-world matrices: {exc}") from None
    if T.shape == (4, 4):
        T = T[None]
    if T.ndim != 3 or T.shape[1:] != (4, 4):
        raise InputError(f"`poses` must have shape (P, 4, 4) or (4, 4), got {T.shape}")
    for i, pose in enumerate(T):
        try:
            check_pose(pose)
        except InputError as exc:
            raise InputError(f"`poses[{i}]`: {exc}") from None
    return T


def _check_size(image_size) -> tuple[int, int]:
    try:
        size = tuple(image_size)
    except TypeError:
        raise InputError(f"`image_size` must be (width, height), got {image_size!r}") from None
    if len(size) != 2 or not all(isinstance(s, (int, np.integer)) for s in size):
        raise InputError(f"`image_size` must be two integers (width, height), got {size!r}")
    return check_int(size[0], "image_size[0] (width)"), check_int(size[1], "image_size[1] (height)")


def _check_bounds(bounds) -> np.ndarray | None:
    if bounds is None:
        return None
    b = np.asarray(bounds, dtype=np.float64)
    if b.shape != (2, 3) or not np.isfinite(b).all() or not (b[0] < b[1]).all():
        raise InputError(
            f"`bounds` must be [[x0, y0, z0], [x1, y1, z1]] with x0 < x1, got {bounds!r}"
        )
    return b


def camera_rays(poses, K, image_size, stride: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Centres and unit ray directions of the pixels of pinhole cameras.

    Parameters
    ----------
    poses : (P, 4, 4) or (4, 4) array
        Camera-to-world transforms, metres (x right, y down, +z forward).
    K : (3, 3) array
        Pinhole intrinsics, pixels.
    image_size : (int, int)
        ``(width, height)``, pixels.
    stride : int
        Every ``stride``-th row and column, from pixel (0, 0), as
        :func:`gpmap3d.sensors.depth.depth_points`.

    Returns
    -------
    centres : (P, 3) float64
        Camera centres (the poses' translations), world frame, metres.
    directions : (P, R, 3) float64
        Unit directions, world frame, of the ``R`` pixels in row-major order; the
        camera-frame ray of pixel ``(u, v)`` is ``K⁻¹ (u, v, 1)ᵀ``, so a return at depth
        ``z`` (along the optical axis) lies ``z / (K⁻¹ (u, v, 1)ᵀ)_z · |K⁻¹ (u, v, 1)ᵀ|``
        along it.
    """
    T = _check_poses(poses)
    K = check_intrinsics(K)
    width, height = _check_size(image_size)
    stride = check_int(stride, "stride")
    v, u = np.meshgrid(np.arange(0, height, stride), np.arange(0, width, stride), indexing="ij")
    pix = np.stack([u.ravel(), v.ravel(), np.ones(u.size)], axis=1).astype(np.float64)
    cam = np.linalg.solve(K, pix.T).T  # (R, 3), z = 1
    cam /= np.linalg.norm(cam, axis=1, keepdims=True)
    return T[:, :3, 3].copy(), np.einsum("pij,rj->pri", T[:, :3, :3], cam)


def cell_gain(var, prior_variance: float, measurement_variance: float, measure: str = "variance"):
    """Expected gain (C,) of observing cells of variance ``var (C,)`` once more.

    ``1/v' = 1/v + 1/v_s − 1/k₀`` (BCM); the gain is ``v − v'`` (``"variance"``, m²) or
    ``½ ln(v / v')`` (``"entropy"``, nats). Variances above the prior count as the prior.
    """
    k0 = float(prior_variance)
    v = np.minimum(np.asarray(var, dtype=np.float64), k0)
    info = 1.0 / measurement_variance - 1.0 / k0  # what one scan adds, 1/m²
    if measure == "variance":
        return v - v / (1.0 + v * info)
    return 0.5 * np.log1p(v * info)


def _box_segment(o, d, lo, hi, t_end):
    """Where rays ``o + t d`` (R, 3) lie inside the box ``[lo, hi]`` within [0, t_end]."""
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d
        a, b = (lo - o) * inv, (hi - o) * inv
    a = np.where(np.isnan(a), -np.inf, a)
    b = np.where(np.isnan(b), np.inf, b)
    t0 = np.maximum(np.minimum(a, b).max(axis=1), 0.0)
    t1 = np.minimum(np.maximum(a, b).min(axis=1), t_end)
    return t0, t1


def view_gain(
    m,
    poses,
    K,
    image_size,
    *,
    max_range: float,
    stride: int = 8,
    behind: float | None = None,
    before: float | None = None,
    variance_threshold: float | str | None = "unknown",
    bounds=None,
    measure: str = "entropy",
    visibility: bool = True,
    measurement_variance: float | None = None,
    caster: RayCaster | None = None,
) -> np.ndarray:
    """Expected information gain of a depth image from each candidate pose.

    Parameters
    ----------
    m : GPMap
    poses : (P, 4, 4) or (4, 4) array
        Candidate camera-to-world transforms, metres (the convention of
        :mod:`gpmap3d.sensors.depth`: x right, y down, +z forward).
    K : (3, 3) array
        Pinhole intrinsics, pixels.
    image_size : (int, int)
        ``(width, height)`` of the depth image, pixels.
    max_range : float
        Sensor range, metres: a ray that meets no likely surface ends there.
    stride : int
        One ray per ``stride`` rows and columns (default 8).
    behind, before : float, optional
        How far past and in front of its hit a ray that hits counts cells, metres
        (default two cells each).
    variance_threshold : float, "unknown", "auto" or None
        Cells of larger variance never stop a ray: "unknown" (default,
        :meth:`GPMap.unknown_variance <gpmap3d.GPMap.unknown_variance>`), "auto" (the
        mesh's threshold, :meth:`GPMap.surface_variance
        <gpmap3d.GPMap.surface_variance>`), a value in m², or None (every cell).
    bounds : (2, 3) array, optional
        ``[min, max]`` corners of a region of interest, metres; only cells inside count.
    measure : {"entropy", "variance"}
        Sum of Gaussian entropy reductions (nats, default) or of variance reductions
        (m²); see the module notes.
    visibility : bool
        Weight each cell by the probability that the ray reaches it (the product of
        ``1 − occupancy`` before it; unknown cells have occupancy 0.5). On by default.
    measurement_variance : float, optional
        Variance one scan leaves at a cell it observes, m² (default
        :meth:`GPMap.surface_variance <gpmap3d.GPMap.surface_variance>`).
    caster : RayCaster, optional
        A snapshot of ``m`` to reuse over calls, built as
        ``m.ray_caster(m.unknown_variance())`` for the default threshold (it replaces
        ``variance_threshold``).

    Returns
    -------
    (P,) float64
        Gain of each pose: m² (variance) or nats (entropy), summed over its cells.

    Raises
    ------
    InputError
        Poses not (P, 4, 4) rigid transforms, a bad ``K`` (3×3, finite, fx, fy > 0),
        ``image_size`` not two positive integers, non-positive ``max_range`` or
        ``stride``, negative ``behind``, bad ``bounds`` or ``measure``, a
        ``measurement_variance`` not in (0, prior).

    Examples
    --------
    >>> import numpy as np
    >>> from gpmap3d import GPMap
    >>> from gpmap3d.nbv import view_gain
    >>> m = GPMap(resolution=0.01, block_size=0.1)
    >>> K = np.array([[20.0, 0, 8], [0, 20.0, 8], [0, 0, 1]])
    >>> m = m.integrate_depth(np.full((16, 16), 0.5), K, np.eye(4), depth_scale=1.0)
    >>> away = np.diag([-1.0, 1.0, -1.0, 1.0])          # the same camera turned around
    >>> g = view_gain(m, [np.eye(4), away], K, (16, 16), max_range=0.6, stride=4)
    >>> bool(g[1] > g[0])                               # the wall seen already gains less
    True
    """
    T = _check_poses(poses)
    K = check_intrinsics(K)
    size = _check_size(image_size)
    max_range = check_positive(max_range, "max_range")
    stride = check_int(stride, "stride")
    res = m.resolution
    behind = 2.0 * res if behind is None else check_positive(behind, "behind", allow_zero=True)
    before = 2.0 * res if before is None else check_positive(before, "before", allow_zero=True)
    if isinstance(variance_threshold, str) and variance_threshold == "unknown":
        variance_threshold = m.unknown_variance()
    box = _check_bounds(bounds)
    measure = check_choice(measure, "measure", MEASURES)
    k0 = m.prior_variance
    v_s = m.surface_variance() if measurement_variance is None else measurement_variance
    v_s = check_positive(v_s, "measurement_variance")
    if v_s >= k0:
        raise InputError(
            f"`measurement_variance` ({v_s:g} m²) must be below the prior variance ({k0:g} m²)"
        )
    centres, dirs = camera_rays(T, K, size, stride)  # (P, 3), (P, R, 3)
    n_pose, n_ray = dirs.shape[:2]
    o = np.repeat(centres, n_ray, axis=0)
    d = dirs.reshape(-1, 3)
    # 1. The first likely surface of each ray, else max_range; then a little past it.
    t_end = np.full(len(d), max_range)
    t_start = np.zeros(len(d))
    if m.n_blocks:
        caster = m.ray_caster(variance_threshold) if caster is None else caster
        hits = caster.cast(o, d, max_range)
        t_end[hits.hit] = hits.distance[hits.hit]
        t_start[hits.hit] = np.maximum(t_end[hits.hit] - before, 0.0)
    t_end = np.minimum(t_end + behind, max_range)
    if box is not None:
        b0, t_end = _box_segment(o, d, box[0], box[1], t_end)
        t_start = np.maximum(t_start, b0)
    # 2. Samples every cell along each ray, counted once per view, in batches of views.
    grid = caster.grid_values if caster is not None else None
    n_samples = np.where(t_end >= t_start, np.floor((t_end - t_start) / res) + 1, 0)
    n_samples = n_samples.astype(np.int64).reshape(n_pose, n_ray)
    per_view = n_samples.sum(axis=1)
    gains = np.zeros(n_pose)
    first = 0
    while first < n_pose:
        last = first + 1
        while last < n_pose and per_view[first : last + 1].sum() <= _BATCH_SAMPLES:
            last += 1
        rays = slice(first * n_ray, last * n_ray)
        ends = (o[rays], d[rays], t_start[rays], n_samples[first:last].ravel())
        opts = (k0, v_s, measure, visibility)
        gains[first:last] = _batch_gain(m, grid, *ends, n_ray, *opts)
        first = last
    return gains


def _batch_gain(m, grid, o, d, t_start, n, n_ray, k0, v_s, measure, visibility):
    """Gains of the views of one batch of rays (``n_ray`` consecutive rays per view)."""
    n_view = len(n) // n_ray
    out = np.zeros(n_view)
    if not n.sum():
        return out
    res = m.resolution
    ray = np.repeat(np.arange(len(n)), n)
    start = np.cumsum(n) - n
    k = np.arange(len(ray)) - start[ray]  # sample number along its ray
    xyz = o[ray] + (t_start[ray] + k * res)[:, None] * d[ray]
    ijk = np.floor(xyz / res).astype(np.int64)
    view = ray // n_ray
    # One code per (view, cell): cells counted once per view.
    lo = ijk.min(axis=0)
    span = ijk.max(axis=0) - lo + 1
    if float(n_view) * float(np.prod(span.astype(float))) >= 2.0**62:
        raise InputError("the rays span too many cells: lower max_range or give bounds")
    rel = ijk - lo
    code = ((view * span[0] + rel[:, 0]) * span[1] + rel[:, 1]) * span[2] + rel[:, 2]
    cells, inverse = np.unique(code, return_inverse=True)
    rem, cz = np.divmod(cells, span[2])
    rem, cy = np.divmod(rem, span[1])
    cview, cx = np.divmod(rem, span[0])
    cijk = np.stack([cx, cy, cz], axis=1) + lo
    # Variance of each distinct cell: the map's fused cell (the prior where absent).
    if grid is not None:
        mean, var = grid.cell_values(cijk)
    else:
        mean, var = np.zeros(len(cijk)), np.full(len(cijk), k0)
    g = cell_gain(var, k0, v_s, measure)
    if visibility:
        # P(ray reaches sample) = Π (1 − p) over the samples before it on its ray; a cell
        # takes the largest over the rays and samples that see it.
        # The map's occupancy (:meth:`GPMap.occupancy`: PLSC and the rays' counts) of
        # each cell; 0.5 at the prior where no ray passed.
        p = np.clip(m._occupancy((cijk + 0.5) * res, mean, var), 0.0, _P_MAX)
        log_free = np.log1p(-p[inverse])
        cum = np.cumsum(log_free) - log_free  # exclusive, over all samples
        w_sample = np.exp(cum - cum[start[ray]])
        w = np.zeros(len(cells))
        np.maximum.at(w, inverse, w_sample)
        g = g * w
    out += np.bincount(cview, weights=g, minlength=n_view)
    return out


def ranking(gains) -> np.ndarray:
    """Indices (P,) int64 that order ``gains (P,)`` from the largest; ties keep input order."""
    g = np.asarray(gains, dtype=np.float64).reshape(-1)
    return np.argsort(-g, kind="stable")


def touch_gain(g, points) -> np.ndarray:
    """Posterior variance (N,) of the GPIS signed distance at candidate touch points.

    Parameters
    ----------
    g : GPIS
        A fitted implicit surface.
    points : (N, 3) array
        Candidate contact points, input units.

    Returns
    -------
    (N,) float64
        ``g.predict(points).var``, input units²: touch where it is largest (:func:`ranking`).
    """
    return np.asarray(g.predict(points).var, dtype=np.float64)


class ViewPlanning:
    """Mixin of :class:`~gpmap3d.GPMap`: :meth:`view_gain` (:func:`view_gain`)."""

    def view_gain(self, poses, K, image_size, *, max_range: float, stride: int = 8, **options):
        """Expected information gain (P,) of a depth image from each candidate pose
        ``poses (P, 4, 4)`` (camera-to-world, metres), intrinsics ``K (3, 3)``,
        ``image_size`` (width, height): :func:`gpmap3d.nbv.view_gain` (``options``:
        ``behind``, ``before``, ``variance_threshold``, ``bounds``, ``measure``,
        ``visibility``, ``measurement_variance``, ``caster``). Order with
        :func:`gpmap3d.nbv.ranking`."""
        return view_gain(self, poses, K, image_size, max_range=max_range, stride=stride, **options)


class TouchPlanning:
    """Mixin of :class:`~gpmap3d.gpis.GPIS`: :meth:`touch_gain` and :meth:`touch_ranking`."""

    def touch_gain(self, points) -> np.ndarray:
        """Posterior variance (N,) of the signed distance at candidate touch points
        ``(N, 3)``, input units² (:func:`gpmap3d.nbv.touch_gain`)."""
        return touch_gain(self, points)

    def touch_ranking(self, points) -> np.ndarray:
        """Indices (N,) of ``points`` from the most uncertain (the next touch) down."""
        return ranking(touch_gain(self, points))
