"""Recursive Bayesian Committee Machine state in information form (Kim & Kim 2014, Sec. 5).

Per cell (static cell assumption, Eqs. 21-22, with λ = 1/σ²)::

    ξ ← ξ + μ_t / σ_t²,   λ ← λ + 1/σ_t² − λ0,   mean = ξ/λ,   var = 1/λ

Per block (static block assumption, Eqs. 17-18)::

    ξ ← ξ + Σ_t⁻¹ μ_t,   Λ ← Λ + Σ_t⁻¹ − K**⁻¹

The block state is kept in the prior-whitened basis ``g = L0⁻¹ f`` (``K** = L0 L0ᵀ``):
``Λ̃ = L0ᵀ Λ L0`` and ``ξ̃ = L0ᵀ ξ``. This is the same information, in a basis where the
prior is the identity, so Λ̃ ⪰ I is always well conditioned (Λ itself has the
condition number of K**, about 1e10 on a 10³-cell block). A cell or block never
predicted keeps the prior: mean 0 and variance k(x, x).

Both states share one interface (:class:`~gpmap3d.information.InformationState`), so
the map never asks which one it holds: ``increments`` runs the engine call that suits
the state, ``add`` applies its result, and ``to_arrays`` / ``append_arrays`` are the
map file's arrays. Storage is paged (:mod:`gpmap3d.storage`), so growing the map never
copies it.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Mapping

import numpy as np
import torch

from . import engine, threads
from .information import Increments, InformationState
from .kernels import Kernel
from .localgp import cholesky_jitter, prior_factor
from .storage import LowerTiles, PagedRows

__all__ = [
    "STATES",
    "BlockState",
    "CellState",
    "Increments",
    "InformationState",
    "new_state",
]

logger = logging.getLogger(__name__)


def _host(t: torch.Tensor) -> np.ndarray:
    return t.detach().cpu().numpy()


class CellState(InformationState):
    """Per-cell information state: ξ and λ for every cell of every predicted block.

    Parameters
    ----------
    n_cells : int
        Cells per block, m³.
    prior_var : float
        k(x, x); λ0 = 1 / prior_var.

    Notes
    -----
    Its :meth:`increments` are computed in full before :meth:`fuse` sees them, so a scan
    whose prediction fails leaves the state untouched.
    """

    kind = "cell"

    def __init__(self, n_cells: int, prior_var: float, *, dtype, device, page: int = 256):
        self.n_cells = n_cells
        self.prior_var = float(prior_var)
        self.xi = PagedRows((n_cells,), page, 0.0, dtype=dtype, device=device)
        self.lam = PagedRows((n_cells,), page, 1.0 / self.prior_var, dtype=dtype, device=device)

    @classmethod
    def at_prior(cls, kernel, theta, offsets, prior_var) -> CellState:
        return cls(offsets.shape[0], prior_var, dtype=offsets.dtype, device=offsets.device)

    @staticmethod
    def array_shapes(n_blocks: int, n_cells: int) -> dict[str, tuple[int, ...]]:
        return {"xi": (n_blocks, n_cells), "lam": (n_blocks, n_cells)}

    def __len__(self) -> int:
        return len(self.xi)

    def extend(self, n: int) -> None:
        self.xi.extend(n)
        self.lam.extend(n)

    @property
    def nbytes(self) -> int:
        """Memory of the state, bytes: ξ and λ, 8 bytes per cell in float32, 16 in float64."""
        return self.xi.nbytes + self.lam.nbytes

    def take(self, rows: np.ndarray, page: int | None = None) -> CellState:
        t = CellState(
            self.n_cells,
            self.prior_var,
            dtype=self.xi.dtype,
            device=self.xi.device,
            page=page or self.xi.page,
        )
        t.extend(len(rows))
        new = np.arange(len(rows))
        t.xi.set(new, self.xi.gather(rows))
        t.lam.set(new, self.lam.gather(rows))
        return t

    def forget(self, rows: np.ndarray, keep: float) -> None:
        lam0 = 1.0 / self.prior_var
        self.xi.set(rows, keep * self.xi.gather(rows))
        self.lam.set(rows, lam0 + keep * (self.lam.gather(rows) - lam0))

    def absorb(self, rows: np.ndarray, other: CellState, other_rows: np.ndarray) -> None:
        self.add(
            rows, other.xi.gather(other_rows), other.lam.gather(other_rows) - 1.0 / self.prior_var
        )

    def truncate(self, n: int) -> None:
        self.xi.truncate(n)
        self.lam.truncate(n)

    def put(self, rows: np.ndarray, saved: CellState) -> None:
        new = np.arange(len(rows))
        self.xi.set(rows, saved.xi.gather(new))
        self.lam.set(rows, saved.lam.gather(new))

    def increments(self, problem, executor=None) -> list[Increments]:
        """One batch: every block of the scan with its summed ``Σ μ/σ²`` and
        ``Σ (1/σ² − λ0)`` (K, m³) (:func:`~gpmap3d.engine.cell_increments`)."""
        dxi, dlam = engine.cell_increments(problem, executor)
        return [(np.arange(problem.chunks.n_blocks), dxi, dlam)]

    def add(self, rows: np.ndarray, dxi: torch.Tensor, dlam: torch.Tensor) -> None:
        """Eqs. 21-22: add the summed increments ``Σ μ/σ²`` and ``Σ (1/σ² − λ0)`` (R, m³)
        to distinct rows."""
        self.xi.add(rows, dxi)
        self.lam.add(rows, dlam)

    def mean_var(self, rows: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        lam = self.lam.gather(rows)
        return self.xi.gather(rows) / lam, 1.0 / lam

    def cell_mean_var(
        self, rows: np.ndarray, cols: np.ndarray
    ) -> tuple[torch.Tensor, torch.Tensor]:
        lam = self.lam.gather_elements(rows, cols)
        return self.xi.gather_elements(rows, cols) / lam, 1.0 / lam

    def to_arrays(self) -> dict[str, np.ndarray]:
        """``xi`` and ``lam`` (K, m³): the information vector and precision of every cell."""
        rows = np.arange(len(self))
        return {"xi": _host(self.xi.gather(rows)), "lam": _host(self.lam.gather(rows))}

    def append_arrays(self, arrays: Mapping[str, np.ndarray]) -> None:
        rows = np.arange(len(self), len(self) + len(arrays["xi"]))
        self.extend(len(rows))
        for table, name in ((self.xi, "xi"), (self.lam, "lam")):
            table.set(rows, torch.as_tensor(arrays[name], dtype=table.dtype, device=table.device))


class BlockState(InformationState):
    """Per-block information state (dependent prediction), whitened by the prior.

    Parameters
    ----------
    kernel, theta
        Covariance function and hyperparameters.
    offsets : (m³, 3) tensor
        A block's cell centres relative to its corner (the state's dtype and device).
    prior_var : float
        k(x, x).

    Notes
    -----
    Only the lower block triangle of each Λ̃ is stored (:class:`~gpmap3d.storage.LowerTiles`);
    factorisations read the lower triangle only.
    The posterior of a block (``mean = L0 Λ̃⁻¹ ξ̃``, ``var = diag(L0 Λ̃⁻¹ L0ᵀ)``, O(m⁹)) is
    computed when it is first asked for after an update, not at every update: a block
    seen by k scans is then factorised once instead of k times, as OctoMap defers its
    inner-node updates.
    Its :meth:`increments` are computed batch by batch while :meth:`fuse` consumes them
    (bounded memory: a Q×Q increment per chunk is never formed).
    """

    kind = "block"

    def __init__(
        self,
        kernel,
        theta,
        offsets: torch.Tensor,
        prior_var: float,
        *,
        page: int = 8,
        row_page: int = 256,
    ):
        n = offsets.shape[0]
        dtype, device = offsets.dtype, offsets.device
        self.n_cells = n
        self.prior_var = float(prior_var)
        self._prior = (kernel, theta, offsets)
        self._L0: torch.Tensor | None = None
        self.xi_w = PagedRows((n,), row_page, 0.0, dtype=dtype, device=device)
        self.lam_w = LowerTiles(n, 4, page, dtype=dtype, device=device)
        # Mean and variance of the blocks whose posterior is up to date.
        self.mean = PagedRows((n,), row_page, 0.0, dtype=dtype, device=device)
        self.var = PagedRows((n,), row_page, self.prior_var, dtype=dtype, device=device)
        self._stale = np.zeros(0, dtype=bool)
        self.jitter = 0.0  # largest jitter used to factorise a Λ̃ so far

    @classmethod
    def at_prior(cls, kernel, theta, offsets, prior_var) -> BlockState:
        return cls(kernel, theta, offsets, prior_var)

    @property
    def L0(self) -> torch.Tensor:
        """(m³, m³) Cholesky factor of the prior covariance K** of a block's cells (the same
        for every block, the kernel being stationary); computed on first use."""
        if self._L0 is None:
            self._L0, jitter = prior_factor(*self._prior)
            if float(jitter) > 0:
                logger.info("prior cell covariance needed jitter %.3g", float(jitter))
        return self._L0

    @staticmethod
    def array_shapes(n_blocks: int, n_cells: int) -> dict[str, tuple[int, ...]]:
        return {"xi_w": (n_blocks, n_cells), "lam_w": (n_blocks, n_cells, n_cells)}

    def __len__(self) -> int:
        return len(self.xi_w)

    def extend(self, n: int) -> None:
        """Append ``n`` blocks at the prior (Λ̃ = I, ξ̃ = 0)."""
        self.xi_w.extend(n)
        self.lam_w.extend(n, diagonal=1.0)
        self.mean.extend(n)
        self.var.extend(n)
        self._stale = np.concatenate([self._stale, np.zeros(n, dtype=bool)])

    @property
    def nbytes(self) -> int:
        """Memory of the state, bytes: Λ̃ (its lower block triangle), ξ̃, mean and variance."""
        return sum(t.nbytes for t in (self.lam_w, self.xi_w, self.mean, self.var))

    @property
    def n_stale(self) -> int:
        """Blocks whose posterior waits for :meth:`refresh`."""
        return int(self._stale.sum())

    def increments(self, problem, executor=None) -> Iterable[Increments]:
        """Batches of ``(blocks, Ut, ξ̃)`` (:func:`~gpmap3d.engine.block_increments`),
        computed as they are consumed."""
        return engine.block_increments(problem, self.L0, executor)

    def add(self, rows: np.ndarray, Ut: torch.Tensor, xi_w: torch.Tensor) -> None:
        """Eqs. 17-18 in the whitened basis, for a batch of local GPs.

        Parameters
        ----------
        rows : (B,) int64
            Block row of each GP (several GPs may share a block).
        Ut : (B, m³, n) tensor
            From :func:`~gpmap3d.localgp.whitened_information`: GP ``b`` adds
            ``Ut[b] Ut[b]ᵀ = L0ᵀ (Σ_b⁻¹ − K**⁻¹) L0`` to Λ̃ of its block.
        xi_w : (B, m³) tensor
            ``L0ᵀ Σ_b⁻¹ μ_b``, added to ξ̃.
        """
        rows = np.asarray(rows, dtype=np.int64)
        W = Ut.transpose(-1, -2)  # (B, n, m³)
        order = np.argsort(rows, kind="stable")
        uniq, first = np.unique(rows[order], return_index=True)
        bounds = np.append(first, len(order))
        for r, a, b in zip(uniq, bounds[:-1], bounds[1:], strict=True):
            sel = torch.as_tensor(order[a:b], device=W.device)
            Wr = W[sel].reshape(-1, self.n_cells)  # (k·n, m³); padding rows are 0
            # Λ̃ += Σ_k Ut Utᵀ as one rank-(k·n) update, in place in the page.
            self.lam_w.add_gram_(r, Wr)
            self.xi_w.row(r).add_(xi_w[sel].sum(0))
        self._stale[uniq] = True

    def take(self, rows: np.ndarray, page: int | None = None) -> BlockState:
        rows = np.asarray(rows, dtype=np.int64)
        t = BlockState(
            *self._prior,
            self.prior_var,
            page=page or self.lam_w.page,
            row_page=page or self.xi_w.page,
        )
        t._L0 = self._L0
        t.extend(len(rows))
        for i, r in enumerate(rows):  # one m³×m³ matrix at a time: bounded memory
            t.lam_w.copy_row(i, self.lam_w, int(r))
        new = np.arange(len(rows))
        t.xi_w.set(new, self.xi_w.gather(rows))
        t.mean.set(new, self.mean.gather(rows))
        t.var.set(new, self.var.gather(rows))
        t._stale[:] = self._stale[rows]
        t.jitter = self.jitter
        return t

    def forget(self, rows: np.ndarray, keep: float) -> None:
        # In the whitened basis the prior is Λ̃ = I, ξ̃ = 0.
        rows = np.asarray(rows, dtype=np.int64)
        for r in rows:
            self.lam_w.scale_toward_identity_(int(r), keep)
        self.xi_w.set(rows, keep * self.xi_w.gather(rows))
        self._stale[rows] = True

    def absorb(self, rows: np.ndarray, other: BlockState, other_rows: np.ndarray) -> None:
        rows = np.asarray(rows, dtype=np.int64)
        for r, ro in zip(rows, np.asarray(other_rows, dtype=np.int64), strict=True):
            self.lam_w.add_row_(int(r), other.lam_w, int(ro), identity=-1.0)
        self.xi_w.add(rows, other.xi_w.gather(other_rows))
        self._stale[rows] = True

    def truncate(self, n: int) -> None:
        for table in (self.xi_w, self.lam_w, self.mean, self.var):
            table.truncate(n)
        self._stale = self._stale[:n].copy()

    def put(self, rows: np.ndarray, saved: BlockState) -> None:
        rows = np.asarray(rows, dtype=np.int64)
        new = np.arange(len(rows))
        for i, r in enumerate(rows):
            self.lam_w.copy_row(int(r), saved.lam_w, i)
        for name in ("xi_w", "mean", "var"):
            getattr(self, name).set(rows, getattr(saved, name).gather(new))
        self._stale[rows] = saved._stale
        self.jitter = saved.jitter

    def refresh(self, rows: np.ndarray | None = None) -> int:
        """Compute the deferred posterior of the stale blocks among ``rows`` (all if None).

        Returns the number of blocks refreshed.
        """
        stale = np.flatnonzero(self._stale) if rows is None else np.unique(rows)
        stale = stale[self._stale[stale]]
        if len(stale) == 0:  # the common case of a query: nothing to factorise
            return 0
        # Block by block on the map's worker threads, each with one BLAS thread
        # (gpmap3d.threads): a 1000×1000 Cholesky on two spinning OpenMP threads stalls
        # next to another multithreaded process (7.6 s instead of 0.5 s for the bunny).
        L0 = self.L0
        cpu = L0.device.type == "cpu"
        used = 0.0
        with threads.map_work() as workers:
            posteriors = threads.ordered(self._block_posterior, stale, workers if cpu else 1)
            for r, (mean, var, jitter) in zip(stale, posteriors, strict=True):
                self.mean.row(r).copy_(mean)
                self.var.row(r).copy_(var)
                used = max(used, float(jitter))
        self._stale[stale] = False
        self.jitter = max(self.jitter, used)
        if used > 0:
            logger.info("block information needed jitter up to %.3g", used)
        return len(stale)

    def _block_posterior(self, r: int):
        # Λ̃'s strict upper blocks stay 0 in the buffer; the factorisation reads only the
        # lower triangle.
        buf = torch.zeros((self.n_cells,) * 2, dtype=self.L0.dtype, device=self.L0.device)
        return self._posterior(self.lam_w.full(int(r), out=buf), self.xi_w.row(r))

    def _posterior(self, lam_w, xi_w):
        # f = L0 g with g ~ N(Λ̃⁻¹ ξ̃, Λ̃⁻¹):  mean = L0 Λ̃⁻¹ ξ̃,  cov = L0 Λ̃⁻¹ L0ᵀ.
        # One block at a time: 2-D factorisations and solves run at BLAS speed, while a
        # batched solve would copy L0 once per block.
        # The factorisation reads the lower triangle only, so Λ̃ is not symmetrised.
        R, jitter = cholesky_jitter(lam_w[None], what="block information")
        R = R[0]
        mean = self.L0 @ torch.cholesky_solve(xi_w[:, None], R)[:, 0]
        T = torch.linalg.solve_triangular(R, self.L0.T, upper=False)  # R⁻¹ L0ᵀ
        var = torch.linalg.vector_norm(T, dim=0).square_().clamp_(max=self.prior_var)
        return mean, var, jitter[0]

    def mean_var(self, rows: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        self.refresh(rows)
        return self.mean.gather(rows), self.var.gather(rows)

    def cell_mean_var(
        self, rows: np.ndarray, cols: np.ndarray
    ) -> tuple[torch.Tensor, torch.Tensor]:
        self.refresh(rows)
        return self.mean.gather_elements(rows, cols), self.var.gather_elements(rows, cols)

    def to_arrays(self) -> dict[str, np.ndarray]:
        """``xi_w`` (K, m³) and ``lam_w`` (K, m³, m³): the whitened information of every
        block (``lam_w``'s strict upper blocks are 0; its lower triangle is authoritative)."""
        rows = np.arange(len(self))
        return {"xi_w": _host(self.xi_w.gather(rows)), "lam_w": _host(self.lam_w.gather(rows))}

    def append_arrays(self, arrays: Mapping[str, np.ndarray]) -> None:
        rows = np.arange(len(self), len(self) + len(arrays["xi_w"]))
        self.extend(len(rows))
        dtype, device = self.xi_w.dtype, self.xi_w.device
        self.xi_w.set(rows, torch.as_tensor(arrays["xi_w"], dtype=dtype, device=device))
        self.lam_w.set(rows, torch.as_tensor(arrays["lam_w"], dtype=dtype, device=device))
        self._stale[rows] = True  # posteriors are computed on first use

    def information(self, rows: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        """The information vector ξ (R, m³) and matrix Λ (R, m³, m³) in the cell basis.

        ``Λ = L0⁻ᵀ Λ̃ L0⁻¹``, ``ξ = L0⁻ᵀ ξ̃``; for inspection and tests (ill-conditioned).
        """
        lam_w = self.lam_w.gather(rows)
        lam_w = torch.tril(lam_w) + torch.tril(lam_w, -1).transpose(-1, -2)
        L0 = self.L0.expand_as(lam_w)
        A = torch.linalg.solve_triangular(L0.transpose(-1, -2), lam_w, upper=True)  # L0⁻ᵀ Λ̃
        # Λ = A L0⁻¹, so Λᵀ = L0⁻ᵀ Aᵀ.
        lam = torch.linalg.solve_triangular(
            L0.transpose(-1, -2), A.transpose(-1, -2), upper=True
        ).transpose(-1, -2)
        xi = torch.linalg.solve_triangular(
            L0.transpose(-1, -2), self.xi_w.gather(rows)[..., None], upper=True
        )[..., 0]
        return xi, lam


#: The state class of each ``GPMap(update=...)`` mode.
STATES: dict[str, type[InformationState]] = {"cell": CellState, "block": BlockState}


def new_state(
    update: str,
    kernel: Kernel,
    theta: Mapping[str, torch.Tensor],
    offsets: torch.Tensor,
    prior_var: float,
) -> InformationState:
    """An empty state of mode ``update`` (``"cell"`` or ``"block"``).

    See :meth:`InformationState.at_prior`.
    """
    return STATES[update].at_prior(kernel, theta, offsets, prior_var)
