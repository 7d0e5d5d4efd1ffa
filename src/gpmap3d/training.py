"""Hyperparameter training by the sum of block log marginal likelihoods (Kim & Kim 2014, Eq. 13).

Each scan's training points are grouped by block (the paper's ``y^i``; or by extended
block), each group is split into chunks of at most ``max_points_per_gp`` as the map
does, and the sum of the chunks' log marginal likelihoods over a random, seeded subset
of blocks, plus a weak log-normal prior, is maximised with L-BFGS-B from several starts.
With several starts, a quarter of the sampled (scan, block) terms (:data:`HELDOUT_SHARE`)
is held out: each start runs a few iterations on the rest, and the one whose values give
the held-out terms the highest log marginal likelihood is run to the end.
The search space, its scale-aware bounds and the prior are those of
:mod:`gpmap3d.regularisation`: the prior's rms gradient G is not trained by the
likelihood by default (``sigma_f`` follows the length-scales), because the likelihood of
these targets alone drives σ_f to a noise-only field on noisy depth data. On request
(``select_gradient=True``), after the likelihood fit, G is chosen among a few
candidates by the held-out occupancy log-loss of cells the scans label themselves
(:mod:`gpmap3d.gradientselect`).
"""

from __future__ import annotations

import dataclasses
import logging
import time
import warnings
from collections.abc import Iterable, Sequence

import numpy as np
import torch

from . import localgp
from ._validation import check_choice, check_int
from .blocks import CHUNKINGS, BlockGrid
from .exceptions import ConvergenceWarning, InputError
from .gradientselect import selected_hyperparameters, selection_wanted
from .kernels import HYPERPARAMETER_NAMES, Hyperparameters, Kernel
from .optim import minimise
from .regularisation import (
    SEARCH_NAMES,
    TrainingPrior,
    default_prior,
    gradient_scale,
    hyperparameters_of,
)
from .trainingdata import prepare_scans, training_gps

__all__ = [
    "HyperparameterFit",
    "default_starts",
    "fit_hyperparameters",
    "maximise_lml",
    "prepare_scans",
]

logger = logging.getLogger(__name__)

#: L-BFGS-B iterations each start gets before the best one is run to the end.
SCREEN_ITERATIONS = 10

#: Share of the sampled (scan, block) terms :func:`fit_hyperparameters` holds out to
#: choose between starts by their log marginal likelihood (when there are several).
HELDOUT_SHARE = 0.25


@dataclasses.dataclass(frozen=True)
class HyperparameterFit:
    """Result of :func:`fit_hyperparameters`.

    Attributes
    ----------
    hyperparameters : dict
        Fitted values of all four hyperparameters.
    initial : dict
        Values at the start the fit was continued from (the best of ``starts``).
    history : list of float
        The maximised objective, the summed block log marginal likelihood plus the log
        prior (nats), after each L-BFGS iteration of the chosen start (the first entry
        is at that start). Without a prior it is the summed log marginal likelihood.
    trained : tuple of str
        Names that were optimised (the others were held fixed; ``sigma_f`` is trained
        through the prior's rms gradient, and otherwise follows the length-scales).
    n_blocks, n_gps, n_points : int
        Size of the training subset.
    success : bool
    message : str
        From the optimiser.
    seconds : float
    lml : float
        Summed log marginal likelihood at the fitted values, nats.
    heldout_lml : float
        The same over the held-out (scan, block) terms that chose the start (NaN when
        none were held out).
    gradient : float
        rms gradient magnitude of the fitted prior, G = σ_f √(3κ).
    bounds : dict
        ``{name: (low, high)}`` the search used (names of
        :data:`~gpmap3d.regularisation.SEARCH_NAMES`).
    starts : list of dict
        Every start: ``{"initial": dict, "objective": float, "heldout": float}``, the
        training objective and the held-out log marginal likelihood after
        :data:`SCREEN_ITERATIONS` iterations (or the whole fit for a single start).
    gradient_selection : dict or None
        :meth:`GradientSelection.as_dict <gpmap3d.gradientselect.GradientSelection.as_dict>`
        of the choice of G by held-out occupancy log-loss (the candidates, their
        log-losses and standard errors, the chosen G, the seconds), or None when G was
        not selected. ``hyperparameters`` and ``gradient`` hold the chosen G; ``lml``,
        ``heldout_lml`` and ``history`` are those of the likelihood fit before it.
    """

    hyperparameters: dict
    initial: dict
    history: list
    trained: tuple
    n_blocks: int
    n_gps: int
    n_points: int
    success: bool
    message: str
    seconds: float
    lml: float = float("nan")
    heldout_lml: float = float("nan")
    gradient: float = float("nan")
    bounds: dict = dataclasses.field(default_factory=dict)
    starts: list = dataclasses.field(default_factory=list)
    gradient_selection: dict | None = None


def default_starts(
    initial: Hyperparameters | None, kernel: Kernel, grid: BlockGrid, gap: float
) -> list[Hyperparameters]:
    """The starts of a fit: ``initial``, the scale-aware start, and ``initial`` with its
    lengths ×½ and ×2 or its noise ×⅒ and ×10.

    The scale-aware start is :meth:`Hyperparameters.for_grid` (the paper's values carried
    to this grid; it is also ``initial`` when that is None). The halved and doubled
    lengths keep ``initial``'s rms prior gradient G (``sigma_f`` scales with them). A
    start only sets the names that are trained (:func:`maximise_lml`), and equal starts
    are run once.
    """
    scaled = Hyperparameters.for_grid(grid.resolution, grid.block_size, gap)
    base = scaled if initial is None else initial
    out = [base, scaled]
    for f in (0.5, 2.0):
        # c(r) depends on r/ℓ only, so κ scales as 1/f² and σ_f × f keeps G.
        lengths = {k: getattr(base, k) * f for k in ("sigma_f", "ell_m", "ell_s")}
        out.append(dataclasses.replace(base, **lengths))
    out += [dataclasses.replace(base, noise_std=base.noise_std * f) for f in (0.1, 10.0)]
    unique: list[Hyperparameters] = []
    for h in out:
        if h not in unique:
            unique.append(h)
    return unique


def fit_hyperparameters(
    scans: Iterable,
    *,
    kernel: Kernel,
    initial: Hyperparameters | None = None,
    grid: BlockGrid,
    gap: float,
    max_points_per_gp: int | None = 100,
    max_blocks: int = 256,
    train: Sequence[str] | None = None,
    neighbourhood: str = "block",
    chunking: str = "compact",
    bounds: dict | None = None,
    prior: TrainingPrior | str | None = "auto",
    starts: Sequence | str = "auto",
    maxiter: int = 100,
    seed: int = 0,
    select_gradient: bool = False,
    gradient_candidates: Sequence[float] | None = None,
    fusion: str = "bcm",
    device: str | torch.device = "cpu",
    dtype: torch.dtype = torch.float64,
) -> HyperparameterFit:
    """Maximise the sum of block log marginal likelihoods (plus a weak prior) over a
    random subset of blocks, from several starts; then choose the prior's rms gradient
    G by held-out occupancy log-loss.

    Parameters
    ----------
    scans : iterable of (points, origin)
    kernel : Kernel
    initial : Hyperparameters, optional
        The first start; the names not trained keep its values (its rms gradient G when
        ``sigma_f`` is not trained). None: the scale-aware start
        (:meth:`Hyperparameters.for_grid` of ``grid`` and ``gap``).
    grid : BlockGrid
    gap : float
    max_points_per_gp : int or None
        Chunk cap, as in the map.
    max_blocks : int
        Size of the random subset of (scan, block) terms.
    train : sequence of str, optional
        Names to optimise; default ``noise_std`` only. The kernel's length-scales may be
        added (``sigma_f`` then follows them at a fixed G), and ``sigma_f`` (which trains
        G). See :mod:`gpmap3d.regularisation` for why σ_f and the lengths are held by
        default: on the demo scene, the bunny and the 3DMatch frames their likelihood
        optimum is a low-amplitude field whose mesh is empty or worse.
    neighbourhood : {"block", "extended"}
        Group points by their own block (the paper's Eq. 13) or by extended block.
    chunking : {"compact", "random"}
        How groups above the cap are split, as the map's ``chunking``.
    bounds : dict, optional
        ``{name: (low, high)}`` in natural units for names of
        :data:`~gpmap3d.regularisation.SEARCH_NAMES` (``gradient`` for σ_f), replacing
        those of the prior.
    prior : TrainingPrior, "auto" or None
        "auto": :func:`~gpmap3d.regularisation.default_prior` (scale-aware bounds and a
        weak log-normal prior); None: the bare likelihood, with bounds start/1000 ..
        start×1000 unless given.
    starts : "auto" or sequence of Hyperparameters / dict
        "auto": :func:`default_starts`. Each start runs :data:`SCREEN_ITERATIONS`
        L-BFGS iterations on the training terms; the best by the log marginal likelihood
        of the held-out terms (:data:`HELDOUT_SHARE` of them; by the penalised training
        objective when too few blocks to hold any out) runs to ``maxiter``.
    maxiter : int
        L-BFGS-B iterations of the chosen start.
    seed : int
        Seeds the chunking, the block subset and the G selection.
    select_gradient : bool
        After the likelihood fit, choose G (σ_f at the fitted lengths) among
        ``gradient_candidates`` by the held-out log-loss of PLSC occupancy on cells the
        scans label themselves (:func:`gpmap3d.gradientselect.select_gradient`; the
        lengths and noise are held). Default False: G stays at the start's. The
        selection favours free-space occupancy (la3dm: held-out AUC 0.744 → 0.844) but
        chooses lower G on the bunny and the 3DMatch frames, whose meshes it makes
        worse (see :mod:`gpmap3d.gradientselect`).
    gradient_candidates : sequence of float, optional
        The G values tried; default the start's G times
        :data:`~gpmap3d.gradientselect.GRADIENT_FACTORS`.
    fusion : {"bcm", "rbcm", "gpoe"}
        The map's fusion rule, used by the G selection.

    Returns
    -------
    HyperparameterFit

    Raises
    ------
    InputError
        Bad options, or ``select_gradient=True`` with ``sigma_f`` in ``train`` (the
        likelihood then trains G).
    """
    t0 = time.perf_counter()
    neighbourhood = check_choice(neighbourhood, "neighbourhood", ("block", "extended"))
    chunking = check_choice(chunking, "chunking", CHUNKINGS)
    max_blocks = check_int(max_blocks, "max_blocks")
    select_gradient = selection_wanted(select_gradient, train)
    if isinstance(prior, str):
        prior = (
            default_prior(kernel, grid, gap) if check_choice(prior, "prior", ("auto",)) else None
        )
    if prior is not None:
        prior = prior.with_bounds(bounds)
        bounds = prior.bounds
    if isinstance(starts, str):
        check_choice(starts, "starts", ("auto",))
        starts = default_starts(initial, kernel, grid, gap)
    else:
        starts = [Hyperparameters.from_any(h) for h in starts]
        if initial is not None:
            starts = [initial, *starts]
    scans = prepare_scans(scans, gap)
    rng = np.random.default_rng(seed)
    Xp, yp, valid, terms = training_gps(
        scans, grid, gap, max_points_per_gp, max_blocks, neighbourhood, chunking, rng
    )
    n_blocks = int(terms.max()) + 1
    # Terms are numbered in a random order: the last share of them is held out to
    # choose between the starts (when there are several and enough terms).
    n_held = round(HELDOUT_SHARE * n_blocks) if len(starts) > 1 else 0
    held = terms >= n_blocks - n_held
    validation = None
    if 0 < n_held < n_blocks:
        validation = (Xp[held], yp[held], valid[held])
        Xp, yp, valid = Xp[~held], yp[~held], valid[~held]
    fit = maximise_lml(
        Xp,
        yp,
        valid,
        validation=validation,
        kernel=kernel,
        initial=starts,
        train=train,
        bounds=bounds,
        prior=prior,
        maxiter=maxiter,
        device=device,
        dtype=dtype,
    )
    if select_gradient:
        hp, sel = selected_hyperparameters(
            scans,
            kernel=kernel,
            hyperparameters=fit.hyperparameters,
            grid=grid,
            gap=gap,
            max_points_per_gp=max_points_per_gp,
            chunking=chunking,
            fusion=fusion,
            candidates=gradient_candidates,
            seed=seed,
        )
        fit = dataclasses.replace(
            fit, hyperparameters=hp, gradient=sel.chosen, gradient_selection=sel.as_dict()
        )
    return dataclasses.replace(fit, n_blocks=n_blocks, seconds=time.perf_counter() - t0)


def _default_train(kernel: Kernel) -> tuple[str, ...]:
    return ("noise_std",)


def _search_bounds(start: dict, names: Sequence[str], bounds: dict | None) -> dict:
    """Bounds of the searched names: given ones, else start/1000 .. start×1000."""
    bounds = dict(bounds or {})
    unknown = set(bounds) - set(SEARCH_NAMES)
    if unknown:
        raise InputError(f"unknown bounds {sorted(unknown)}; valid names are {list(SEARCH_NAMES)}")
    return {k: bounds.get(k, (start[k] / 1e3, start[k] * 1e3)) for k in names}


def maximise_lml(
    X: np.ndarray,
    y: np.ndarray,
    valid: np.ndarray,
    *,
    kernel: Kernel,
    initial: Hyperparameters | Sequence[Hyperparameters],
    train: Sequence[str] | None = None,
    bounds: dict | None = None,
    prior: TrainingPrior | None = None,
    maxiter: int = 100,
    validation: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
    device: str | torch.device = "cpu",
    dtype: torch.dtype = torch.float64,
) -> HyperparameterFit:
    """Maximise the summed log marginal likelihood (plus a log prior) of a padded batch
    of independent GPs.

    Parameters
    ----------
    X : (G, n, 3) array
        Inputs of each GP, padded.
    y : (G, n) array
        Targets.
    valid : (G, n) bool array
        Real points.
    kernel, train, maxiter
        As in :func:`fit_hyperparameters`.
    initial : Hyperparameters or sequence of them
        One start, or several: each runs :data:`SCREEN_ITERATIONS` iterations and the
        best continues.
    bounds : dict, optional
        ``{name: (low, high)}`` for the searched names (``gradient`` for σ_f); default
        start/1000 .. start×1000 of the first start.
    prior : TrainingPrior, optional
        Adds its log density to the objective (its bounds are not used here: pass them
        as ``bounds``).
    validation : (X, y, valid) arrays, optional
        Held-out GPs, shaped as ``X``, ``y``, ``valid``: with several starts, the start
        whose screened values give them the highest summed log marginal likelihood is
        continued (instead of the one with the best training objective).

    Returns
    -------
    HyperparameterFit
        ``n_blocks`` is the number of GPs here.
    """
    t0 = time.perf_counter()
    maxiter = check_int(maxiter, "maxiter")
    starts = [initial] if isinstance(initial, Hyperparameters) else list(initial)
    if not starts:
        raise InputError("no start given")
    train = tuple(train) if train is not None else _default_train(kernel)
    unknown = set(train) - set(HYPERPARAMETER_NAMES)
    if unknown or not train:
        raise InputError(
            f"`train` must name some of {list(HYPERPARAMETER_NAMES)}, got {list(train)}"
        )
    # The search space: G instead of sigma_f (see gpmap3d.regularisation).
    names = tuple("gradient" if k == "sigma_f" else k for k in train)
    Xt = torch.as_tensor(X, dtype=dtype, device=device)
    yt = torch.as_tensor(y, dtype=dtype, device=device)
    mask = torch.as_tensor(valid, device=device)
    n_points = int(np.asarray(valid).sum())
    if n_points == 0:
        raise InputError("no training points")

    def search_point(h: Hyperparameters) -> dict[str, float]:
        d = h.to_dict()
        return {
            "gradient": gradient_scale(kernel, d),
            **{k: d[k] for k in ("ell_m", "ell_s", "noise_std")},
        }

    first = search_point(starts[0])
    box = _search_bounds(first, names, bounds)
    # A start sets the trained names only; the others keep the first start's values.
    points = []
    for h in starts:
        point = {k: (v if k in names else first[k]) for k, v in search_point(h).items()}
        if point not in points:
            points.append(point)

    def tensors(point: dict[str, float]) -> dict[str, torch.Tensor]:
        return {k: torch.tensor(v, dtype=dtype, device=device) for k, v in point.items()}

    def run(point: dict[str, float], iterations: int):
        fixed = tensors({k: v for k, v in point.items() if k not in names})

        def loss(params: dict[str, torch.Tensor]) -> torch.Tensor:
            search = {**fixed, **params}
            gps = localgp.fit(Xt, yt, mask, kernel, hyperparameters_of(kernel, search))
            objective = localgp.log_marginal_likelihood(gps).sum()
            if prior is not None:
                objective = objective + prior.log_density(params).to(dtype)
            # Per point, so that the scale of the loss does not depend on the data size.
            return -objective / n_points

        res = minimise(
            loss,
            {k: point[k] for k in names},
            positive=set(names),
            bounds=box,
            maxiter=iterations,
            dtype=dtype,
            device=device,
        )
        return res, {**point, **res.params}

    def heldout(point: dict[str, float]) -> float:
        """Summed log marginal likelihood of the validation GPs at ``point``."""
        if validation is None:
            return float("nan")
        Xv, yv, mv = (torch.as_tensor(a, device=device) for a in validation)
        with torch.no_grad():
            theta = hyperparameters_of(kernel, tensors(point))
            gps = localgp.fit(Xv.to(dtype), yv.to(dtype), mv, kernel, theta)
            return float(localgp.log_marginal_likelihood(gps).sum())

    if len(points) > 1:
        with warnings.catch_warnings():  # screening runs stop early on purpose
            warnings.simplefilter("ignore", ConvergenceWarning)
            screened = [run(p, SCREEN_ITERATIONS) for p in points]
        objectives = [-r.history[-1] * n_points for r, _ in screened]
        scores = [heldout(reached) for _, reached in screened]
        best = int(np.argmax(objectives if validation is None else scores))
        screen, reached = screened[best]
        res, reached = run(reached, max(maxiter - SCREEN_ITERATIONS, 1))
        history = [-v * n_points for v in screen.history]
        history += [-v * n_points for v in res.history[1:]]
    else:
        best = 0
        res, reached = run(points[0], maxiter)
        history = [-v * n_points for v in res.history]
        objectives = [history[-1]]
        scores = [heldout(reached)]
    records = [
        {"initial": _hyperparameters(kernel, tensors(p)).to_dict(), "objective": o, "heldout": h}
        for p, o, h in zip(points, objectives, scores, strict=True)
    ]
    search = tensors(reached)
    fitted = _hyperparameters(kernel, search)
    with torch.no_grad():
        gps = localgp.fit(Xt, yt, mask, kernel, fitted.tensors(dtype, device))
        lml = float(localgp.log_marginal_likelihood(gps).sum())
    return HyperparameterFit(
        hyperparameters=fitted.to_dict(),
        initial=records[best]["initial"],
        history=history,
        trained=train,
        n_blocks=len(X),
        n_gps=len(X),
        n_points=n_points,
        success=res.success,
        message=res.message,
        seconds=time.perf_counter() - t0,
        lml=lml,
        heldout_lml=heldout(reached),
        gradient=gradient_scale(kernel, fitted.to_dict()),
        bounds=box,
        starts=records,
    )


def _hyperparameters(kernel: Kernel, search: dict[str, torch.Tensor]) -> Hyperparameters:
    with torch.no_grad():
        theta = hyperparameters_of(kernel, search)
    return Hyperparameters(**{k: float(theta[k]) for k in HYPERPARAMETER_NAMES})
