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

Storage is paged (fixed-size pages of rows), so growing the map never copies it.
"""

from __future__ import annotations

import numpy as np
import torch

from .localgp import cholesky_jitter

__all__ = ["BlockState", "CellState", "LowerTiles", "PagedRows"]


class PagedRows:
    """A growable table of rows of shape ``row_shape``, stored in pages of ``page`` rows."""

    def __init__(self, row_shape: tuple[int, ...], page: int, fill: float, *, dtype, device):
        self.row_shape = tuple(row_shape)
        self.page = int(page)
        self.fill = fill
        self.dtype = dtype
        self.device = torch.device(device)
        self.pages: list[torch.Tensor] = []
        self.n_rows = 0

    def __len__(self) -> int:
        return self.n_rows

    @property
    def nbytes(self) -> int:
        """Memory held by the pages, bytes (whole pages, used or not)."""
        return sum(p.element_size() * p.nelement() for p in self.pages)

    def extend(self, n: int) -> None:
        """Append ``n`` rows filled with ``fill``."""
        self.n_rows += n
        while len(self.pages) * self.page < self.n_rows:
            shape = (self.page, *self.row_shape)
            if self.fill == 0.0 and self.device.type == "cpu":
                # numpy's zeros is calloc: the OS hands out zeroed memory on first touch,
                # while torch.zeros writes every byte once more (7% of a bunny block run).
                np_dtype = torch.empty(0, dtype=self.dtype).numpy().dtype
                p = torch.from_numpy(np.zeros(shape, dtype=np_dtype))
            elif self.fill == 0.0:
                p = torch.zeros(shape, dtype=self.dtype, device=self.device)
            else:
                p = torch.full(shape, self.fill, dtype=self.dtype, device=self.device)
            self.pages.append(p)

    def row(self, r: int) -> torch.Tensor:
        """Row ``r`` as a view into its page (writes go to the table)."""
        page, slot = divmod(int(r), self.page)
        return self.pages[page][slot]

    def _split(self, rows: np.ndarray):
        rows = np.asarray(rows, dtype=np.int64)
        page_of = rows // self.page
        for p in np.unique(page_of):
            sel = np.flatnonzero(page_of == p)
            slots = torch.as_tensor(rows[sel] % self.page, device=self.device)
            yield int(p), torch.as_tensor(sel, device=self.device), slots

    def gather(self, rows: np.ndarray) -> torch.Tensor:
        """Rows ``(R, *row_shape)`` at the given row numbers."""
        out = torch.empty((len(rows), *self.row_shape), dtype=self.dtype, device=self.device)
        for p, sel, slots in self._split(rows):
            out[sel] = self.pages[p][slots]
        return out

    def gather_elements(self, rows: np.ndarray, cols: np.ndarray) -> torch.Tensor:
        """Elements ``(R,)`` at ``(rows[i], cols[i])`` of 1-D rows."""
        out = torch.empty(len(rows), dtype=self.dtype, device=self.device)
        cols_t = torch.as_tensor(np.asarray(cols, dtype=np.int64), device=self.device)
        for p, sel, slots in self._split(rows):
            out[sel] = self.pages[p][slots, cols_t[sel]]
        return out

    def add(self, rows: np.ndarray, values: torch.Tensor) -> None:
        """Add ``values (R, *row_shape)`` to distinct rows."""
        for p, sel, slots in self._split(rows):
            self.pages[p].index_add_(0, slots, values[sel])

    def set(self, rows: np.ndarray, values: torch.Tensor) -> None:
        """Overwrite distinct rows with ``values (R, *row_shape)``."""
        for p, sel, slots in self._split(rows):
            self.pages[p][slots] = values[sel]


class LowerTiles:
    """A growable table of symmetric (Q, Q) matrices, of which only the lower block
    triangle is stored.

    Each matrix is cut into ``pieces × pieces`` tiles of ``t = ceil(Q / pieces)`` rows
    (the last ones zero-padded), and the ``pieces (pieces + 1) / 2`` tiles on or below the
    diagonal are kept, in pages (:class:`PagedRows`): (pieces + 1) / (2 pieces) of the
    memory of full matrices (5/8 for 4 pieces: 5.1 GB → 3.2 GB on the bunny's block
    map), and of the flops of their rank-k updates (torch has no ``syrk``).

    Parameters
    ----------
    n : int
        Matrix size Q.
    pieces : int
        Tiles per side.
    page : int
        Matrices per page.
    """

    def __init__(self, n: int, pieces: int = 4, page: int = 8, *, dtype, device):
        self.n = int(n)
        self.pieces = max(1, min(int(pieces), self.n))
        t = -(-self.n // self.pieces)  # ceil
        self.edges = [min(i * t, self.n) for i in range(self.pieces + 1)]
        self.tiles = [(i, j) for i in range(self.pieces) for j in range(i + 1)]
        self.store = PagedRows((len(self.tiles), t, t), page, 0.0, dtype=dtype, device=device)

    def __len__(self) -> int:
        return len(self.store)

    @property
    def page(self) -> int:
        return self.store.page

    @property
    def nbytes(self) -> int:
        """Memory held by the pages, bytes."""
        return self.store.nbytes

    def _spans(self, r: int):
        """For matrix ``r``: each stored tile (a view, padding cut off) with its rows and
        columns in the full matrix."""
        tiles, e = self.store.row(r), self.edges
        for k, (i, j) in enumerate(self.tiles):
            rs, cs = slice(e[i], e[i + 1]), slice(e[j], e[j + 1])
            yield tiles[k, : e[i + 1] - e[i], : e[j + 1] - e[j]], rs, cs

    def extend(self, n: int, diagonal: float = 0.0) -> None:
        """Append ``n`` matrices equal to ``diagonal`` times the identity."""
        first = len(self.store)
        self.store.extend(n)
        if diagonal:
            for r in range(first, first + n):
                for tile, rs, cs in self._spans(r):
                    if rs == cs:
                        torch.diagonal(tile).fill_(diagonal)

    def add_gram_(self, r: int, W: torch.Tensor) -> None:
        """``M_r += Wᵀ W`` (lower block triangle), in place; ``W`` is (k, Q)."""
        for tile, rs, cs in self._spans(r):
            tile.addmm_(W[:, rs].T, W[:, cs])

    def full(self, r: int, out: torch.Tensor) -> torch.Tensor:
        """Matrix ``r`` into ``out (Q, Q)``: its lower block triangle (the strict upper
        blocks of ``out`` are left as they are)."""
        for tile, rs, cs in self._spans(r):
            out[rs, cs] = tile
        return out

    def gather(self, rows: np.ndarray) -> torch.Tensor:
        """Matrices ``(R, Q, Q)`` at the given rows; their strict upper blocks are 0."""
        s = self.store
        out = torch.zeros((len(rows), self.n, self.n), dtype=s.dtype, device=s.device)
        for i, r in enumerate(np.asarray(rows, dtype=np.int64)):
            self.full(int(r), out[i])
        return out

    def set(self, rows: np.ndarray, values: torch.Tensor) -> None:
        """Overwrite distinct rows with the lower block triangles of ``values (R, Q, Q)``."""
        for i, r in enumerate(np.asarray(rows, dtype=np.int64)):
            for tile, rs, cs in self._spans(int(r)):
                tile.copy_(values[i, rs, cs])

    def copy_row(self, dst: int, src: LowerTiles, r: int) -> None:
        """Row ``dst`` of this table := row ``r`` of ``src`` (same layout)."""
        self.store.row(dst).copy_(src.store.row(r))


class CellState:
    """Per-cell information state: ξ and λ for every cell of every predicted block.

    Parameters
    ----------
    n_cells : int
        Cells per block, m³.
    prior_var : float
        k(x, x); λ0 = 1 / prior_var.
    """

    kind = "cell"

    def __init__(self, n_cells: int, prior_var: float, *, dtype, device, page: int = 256):
        self.n_cells = n_cells
        self.prior_var = float(prior_var)
        self.xi = PagedRows((n_cells,), page, 0.0, dtype=dtype, device=device)
        self.lam = PagedRows((n_cells,), page, 1.0 / self.prior_var, dtype=dtype, device=device)

    def __len__(self) -> int:
        return len(self.xi)

    def extend(self, n: int) -> None:
        """Append ``n`` blocks at the prior."""
        self.xi.extend(n)
        self.lam.extend(n)

    @property
    def nbytes(self) -> int:
        """Memory of the state, bytes: ξ and λ, 16 bytes per cell in float64."""
        return self.xi.nbytes + self.lam.nbytes

    def take(self, rows: np.ndarray) -> CellState:
        """A new state holding blocks ``rows`` of this one, in that order."""
        t = CellState(self.n_cells, self.prior_var, dtype=self.xi.dtype, device=self.xi.device)
        t.extend(len(rows))
        new = np.arange(len(rows))
        t.xi.set(new, self.xi.gather(rows))
        t.lam.set(new, self.lam.gather(rows))
        return t

    def fuse(self, rows: np.ndarray, dxi: torch.Tensor, dlam: torch.Tensor) -> None:
        """Eqs. 21-22: add the summed increments ``Σ μ/σ²`` and ``Σ (1/σ² − λ0)`` (R, m³)."""
        self.xi.add(rows, dxi)
        self.lam.add(rows, dlam)

    def mean_var(self, rows: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        """Fused mean and variance (R, m³) of whole blocks."""
        lam = self.lam.gather(rows)
        return self.xi.gather(rows) / lam, 1.0 / lam

    def cell_mean_var(
        self, rows: np.ndarray, cols: np.ndarray
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Fused mean and variance (R,) of single cells ``(rows[i], cols[i])``."""
        lam = self.lam.gather_elements(rows, cols)
        return self.xi.gather_elements(rows, cols) / lam, 1.0 / lam


class BlockState:
    """Per-block information state (dependent prediction), whitened by the prior.

    Parameters
    ----------
    L0 : (m³, m³) tensor
        Cholesky factor of the prior covariance K** of one block's cells (the same for
        every block, the kernel being stationary).
    prior_var : float
        k(x, x).

    Notes
    -----
    Only the lower block triangle of each Λ̃ is stored (:class:`LowerTiles`);
    factorisations read the lower triangle only.
    The posterior of a block (``mean = L0 Λ̃⁻¹ ξ̃``, ``var = diag(L0 Λ̃⁻¹ L0ᵀ)``, O(m⁹)) is
    computed when it is first asked for after an update, not at every update: a block
    seen by k scans is then factorised once instead of k times, as OctoMap defers its
    inner-node updates.
    """

    kind = "block"

    def __init__(self, L0: torch.Tensor, prior_var: float, *, page: int = 8):
        n = L0.shape[0]
        dtype, device = L0.dtype, L0.device
        self.n_cells = n
        self.prior_var = float(prior_var)
        self.L0 = L0
        self.xi_w = PagedRows((n,), 256, 0.0, dtype=dtype, device=device)
        self.lam_w = LowerTiles(n, 4, page, dtype=dtype, device=device)
        # Mean and variance of the blocks whose posterior is up to date.
        self.mean = PagedRows((n,), 256, 0.0, dtype=dtype, device=device)
        self.var = PagedRows((n,), 256, self.prior_var, dtype=dtype, device=device)
        self._stale = np.zeros(0, dtype=bool)
        self.jitter = 0.0  # largest jitter used to factorise a Λ̃ so far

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

    def take(self, rows: np.ndarray) -> BlockState:
        """A new state holding blocks ``rows`` of this one, in that order."""
        rows = np.asarray(rows, dtype=np.int64)
        t = BlockState(self.L0, self.prior_var, page=self.lam_w.page)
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

    def mark_stale(self, rows: np.ndarray) -> None:
        """Have the posterior of ``rows`` recomputed on next use (after a direct write)."""
        self._stale[np.asarray(rows, dtype=np.int64)] = True

    def refresh(self, rows: np.ndarray | None = None) -> int:
        """Compute the deferred posterior of the stale blocks among ``rows`` (all if None).

        Returns the number of blocks refreshed.
        """
        stale = np.flatnonzero(self._stale) if rows is None else np.unique(rows)
        stale = stale[self._stale[stale]]
        if len(stale) == 0:  # the common case of a query: nothing to factorise
            return 0
        # One buffer for every Λ̃: its strict upper blocks stay 0, the factorisation reads
        # only the lower triangle.
        buf = torch.zeros((self.n_cells,) * 2, dtype=self.L0.dtype, device=self.L0.device)
        for r in stale:
            lam_w = self.lam_w.full(int(r), out=buf)
            mean, var, jitter = self._posterior(lam_w, self.xi_w.row(r))
            self.mean.row(r).copy_(mean)
            self.var.row(r).copy_(var)
            self.jitter = max(self.jitter, float(jitter))
        self._stale[stale] = False
        return len(stale)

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
        """Fused mean and variance (R, m³) of whole blocks."""
        self.refresh(rows)
        return self.mean.gather(rows), self.var.gather(rows)

    def cell_mean_var(
        self, rows: np.ndarray, cols: np.ndarray
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Fused mean and variance (R,) of single cells."""
        self.refresh(rows)
        return self.mean.gather_elements(rows, cols), self.var.gather_elements(rows, cols)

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
