"""The interface of a BCM information state (:mod:`gpmap3d.bcm` implements it).

One row of information per predicted block; :class:`~gpmap3d.blockmap.BlockMap` keeps
the rows' block codes and makes its changes all or nothing with :meth:`take`,
:meth:`put` and :meth:`truncate`.
"""

from __future__ import annotations

import abc
from collections.abc import Iterable, Mapping
from typing import TYPE_CHECKING, ClassVar

import numpy as np
import torch

if TYPE_CHECKING:
    from . import engine
    from .kernels import Kernel

__all__ = ["Increments", "InformationState"]

#: One batch of BCM increments: the index of each item's block in the scan's
#: ``chunks.block_codes``, then the state's own tensors.
Increments = tuple[np.ndarray, torch.Tensor, torch.Tensor]


class InformationState(abc.ABC):
    """The interface of a BCM information state: one row of information per block.

    Rows are the row numbers of :class:`~gpmap3d.blocks.BlockIndex`; a new row holds
    the prior. Subclasses set :attr:`kind` (the ``update`` mode) and implement the
    abstract methods; :meth:`fuse` is shared.
    """

    #: The ``GPMap(update=...)`` mode this state implements.
    kind: ClassVar[str]
    n_cells: int
    prior_var: float

    @classmethod
    @abc.abstractmethod
    def at_prior(
        cls,
        kernel: Kernel,
        theta: Mapping[str, torch.Tensor],
        offsets: torch.Tensor,
        prior_var: float,
    ) -> InformationState:
        """An empty state for blocks whose cells lie at ``offsets (m³, 3)`` from the corner
        (its dtype and device are the state's)."""

    @staticmethod
    @abc.abstractmethod
    def array_shapes(n_blocks: int, n_cells: int) -> dict[str, tuple[int, ...]]:
        """Names and shapes of the arrays of :meth:`to_arrays` (the map file's, version 1)."""

    @abc.abstractmethod
    def __len__(self) -> int:
        """Number of blocks (rows)."""

    @property
    @abc.abstractmethod
    def nbytes(self) -> int:
        """Memory held by the state, bytes."""

    @abc.abstractmethod
    def extend(self, n: int) -> None:
        """Append ``n`` blocks at the prior."""

    @abc.abstractmethod
    def take(self, rows: np.ndarray, page: int | None = None) -> InformationState:
        """A new state holding blocks ``rows`` of this one, in that order, in pages of
        ``page`` blocks (default: this state's; ``len(rows)`` for a copy that will not
        grow, such as an undo copy, holds no unused rows)."""

    @abc.abstractmethod
    def increments(self, problem: engine.ScanProblem, executor=None) -> Iterable[Increments]:
        """Predict every chunk of ``problem`` as this state's BCM increments, in batches."""

    @abc.abstractmethod
    def add(self, rows: np.ndarray, a: torch.Tensor, b: torch.Tensor) -> None:
        """Fuse one batch of increments into blocks ``rows`` (one row per item)."""

    @abc.abstractmethod
    def forget(self, rows: np.ndarray, keep: float) -> None:
        """Pull the information of distinct blocks ``rows`` toward the prior: what the
        scans added so far counts ``keep`` (in (0, 1]) times (exponential forgetting)."""

    @abc.abstractmethod
    def absorb(self, rows: np.ndarray, other: InformationState, other_rows: np.ndarray) -> None:
        """Add to distinct blocks ``rows`` what the scans of ``other`` added to its blocks
        ``other_rows`` (the BCM is a sum of increments over scans: merging maps)."""

    @abc.abstractmethod
    def truncate(self, n: int) -> None:
        """Drop the blocks from row ``n`` on."""

    @abc.abstractmethod
    def put(self, rows: np.ndarray, saved: InformationState) -> None:
        """Overwrite blocks ``rows`` with the blocks of ``saved`` (as from :meth:`take`)."""

    def refresh(self, rows: np.ndarray | None = None) -> int:
        """Compute now any posterior deferred among ``rows`` (all if None); returns how many."""
        return 0

    @abc.abstractmethod
    def mean_var(self, rows: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        """Fused mean and variance (R, m³) of whole blocks."""

    @abc.abstractmethod
    def cell_mean_var(
        self, rows: np.ndarray, cols: np.ndarray
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Fused mean and variance (R,) of single cells ``(rows[i], cols[i])``."""

    @abc.abstractmethod
    def to_arrays(self) -> dict[str, np.ndarray]:
        """Every block's information as host arrays, named and shaped as :meth:`array_shapes`."""

    @abc.abstractmethod
    def append_arrays(self, arrays: Mapping[str, np.ndarray]) -> None:
        """Append the blocks held in ``arrays`` (as from :meth:`to_arrays`), in order."""
