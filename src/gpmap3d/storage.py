"""Paged storage of the BCM information state: growable tables that never copy.

:class:`PagedRows` keeps rows of a fixed shape in fixed-size pages, so appending blocks
never reallocates what is stored; :class:`LowerTiles` keeps symmetric matrices as the
tiles of their lower block triangle, in such pages. Both live on one torch device and
dtype; rows are addressed by the int64 row numbers of :class:`~gpmap3d.blocks.BlockIndex`.
"""

from __future__ import annotations

import numpy as np
import torch

__all__ = ["LowerTiles", "PagedRows"]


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

    def truncate(self, n: int) -> None:
        """Drop the rows from ``n`` on; the freed slots of the last page go back to ``fill``
        (so that a later :meth:`extend` finds them as new)."""
        if not 0 <= n <= self.n_rows:
            raise ValueError(f"cannot truncate {self.n_rows} rows to {n}")
        kept = -(-n // self.page)  # ceil
        del self.pages[kept:]
        if n % self.page:
            self.pages[-1][n % self.page :].fill_(self.fill)
        self.n_rows = n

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

    def truncate(self, n: int) -> None:
        """Drop the matrices from ``n`` on (see :meth:`PagedRows.truncate`)."""
        self.store.truncate(n)

    def scale_toward_identity_(self, r: int, keep: float) -> None:
        """``M_r := keep · M_r + (1 − keep) · I``, in place."""
        self.store.row(r).mul_(keep)
        for tile, rs, cs in self._spans(r):
            if rs == cs:
                torch.diagonal(tile).add_(1.0 - keep)

    def add_row_(self, r: int, src: LowerTiles, rs: int, identity: float = 0.0) -> None:
        """``M_r += src_rs + identity · I`` (same layout), in place."""
        self.store.row(r).add_(src.store.row(rs))
        if identity:
            for tile, a, b in self._spans(r):
                if a == b:
                    torch.diagonal(tile).add_(identity)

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
