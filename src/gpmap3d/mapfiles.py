"""The map's files and memory policy: :class:`MapFiles`, a base of :class:`~gpmap3d.GPMap`.

Saving, loading, cropping (with spilling to a file) and exports to other tools, kept
apart from the mapping itself; the formats live in :mod:`gpmap3d.io`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .exceptions import InputError

__all__ = ["MapFiles"]


class MapFiles:
    """Files of a :class:`~gpmap3d.GPMap` (which provides ``_blocks``, ``mesh``,
    ``known_cells``, ``surface_variance`` and ``resolution``)."""

    # ------------------------------------------------------------------ merging
    def merge(self, other) -> MapFiles:
        """Fuse another map of the same grid, kernel and hyperparameters into this one.

        The BCM in information form is a sum of the scans' increments, so the merge of
        maps built from disjoint sets of scans is the map built from all of them (exactly
        so with ``max_points_per_gp=None``; with chunking, each scan is chunked by the
        generator of the map it went into). Blocks only ``other`` holds are copied; its
        occupancy calibration samples are pooled with this map's and its rays' counts added
        to this map's; ``n_updates`` adds up.
        All or nothing; ``other`` is not changed. Returns ``self``.

        Raises
        ------
        InputError
            If ``other`` is not a map, is this map, or differs in resolution, block size,
            kernel, hyperparameters, update mode, fusion, ray evidence, dtype or device; or
            if the merge would exceed the memory limit (:mod:`gpmap3d.memory`).
        """
        if not isinstance(other, MapFiles):  # GPMap is the one MapFiles
            raise InputError(f"can only merge a GPMap, got {type(other).__name__}")
        if other is self:
            raise InputError("cannot merge a map into itself (its scans would count twice)")
        mine, theirs = self._merge_key(), other._merge_key()
        differ = [k for k in mine if mine[k] != theirs[k]]
        if differ:
            detail = "; ".join(f"{k}: {mine[k]!r} here, {theirs[k]!r} there" for k in differ)
            raise InputError(f"cannot merge maps that differ in {detail}")
        n_new = int((self._blocks.index.lookup(other._blocks.codes) < 0).sum())
        self._check_memory(other.n_blocks, n_new)
        calib = self.calibration.snapshot()
        table = None if self.evidence is None else self.evidence.table
        try:
            self.calibration.merge(other.calibration)
            if self.evidence is not None:
                self.evidence.merge(other.evidence)
            self._blocks.merge(other._blocks)
        except BaseException:
            self.calibration.restore(*calib)
            if table is not None:
                self.evidence.table = table
            raise
        self._n_updates += other.n_updates
        self._scan_origins = np.vstack([self._scan_origins, other._scan_origins])
        self._plsc_stale = self._auto_plsc
        return self

    def _merge_key(self) -> dict:
        """What two maps must share to be merged."""
        return {
            "resolution": self.resolution,
            "block_size": self.block_size,
            "kernel": repr(self.kernel),
            "hyperparameters": self.hyperparameters,
            "update": self.update_mode,
            "fusion": self.fusion,
            "ray_evidence": self.ray_evidence,
            "dtype": str(self.dtype),
            "device": str(self.device),
        }

    # ------------------------------------------------------------------ memory and files
    def crop(self, lo, hi, *, spill=None) -> int:
        """Keep only the blocks that overlap the box ``[lo, hi]`` (corners, metres); drop the
        rest, or first ``spill`` them to a map file of their own (:meth:`save` format,
        loadable for queries and exports). Returns the number of blocks dropped.

        The memory policy: a map stores only predicted blocks, so it grows with the
        observed volume, not the bounding box; ``crop`` bounds it to a region of interest
        (e.g. around a robot). Later scans may predict dropped blocks again, from the prior.
        The rays' counts outside the box are dropped too (a spill file keeps them all).
        """
        keep = self._blocks.overlapping(lo, hi)
        if keep.all():  # an empty map too
            return 0
        drop = np.flatnonzero(~keep)
        if spill is not None:
            from .io.mapfile import save_map

            save_map(self, spill, rows=drop)
        self._blocks = self._blocks.take(np.flatnonzero(keep))
        if self.evidence is not None:
            self.evidence.crop(lo, hi)
        return len(drop)

    def save(self, path) -> Path:
        """Write the map to ``path`` atomically (:func:`gpmap3d.io.mapfile.save_map`): its
        parameters, chunking generator and BCM state, so that :meth:`load` and more updates
        give the same map as an unbroken run. Raises InputError for a missing or read-only
        directory (the previous file is kept) or a kernel that is not a spec string."""
        from .io.mapfile import save_map

        return save_map(self, path)

    @classmethod
    def load(cls, path, *, device: str = "cpu", executor=None) -> MapFiles:
        """Read a map written by :meth:`save` (:func:`gpmap3d.io.mapfile.load_map`);
        ``device`` and ``executor`` as in the constructor. Raises FileFormatError for a
        missing, truncated, corrupted, foreign, newer or inconsistent file (never a
        partial map)."""
        from .io.mapfile import load_map

        return load_map(path, cls, device=device, executor=executor)

    def export_octomap(self, path) -> Path:
        """Write the occupancy of the :meth:`known_cells` as an OctoMap ``.ot`` (each cell's
        probability, as log-odds) or ``.bt`` (occupied / free) file; unknown cells are
        left out, so OctoMap (``OcTree.read`` / ``readBinary``, octovis) sees them as
        unknown."""
        from .io.export import write_octomap

        cells, p = self.known_cells()
        return write_octomap(path, cells.xyz, p, self.resolution)

    def export_mesh(self, path, **mesh_options) -> Path:
        """Write :meth:`mesh` to ``.ply`` (with a ``variance`` vertex property) or ``.obj``."""
        from .io.export import write_mesh

        return write_mesh(path, self.mesh(**mesh_options))

    def export_cells(self, path, *, occupied_only: bool = True) -> Path:
        """Write cells as a ``.ply`` or ``.pcd`` point cloud with occupancy and variance: by
        default only the occupied ones (p > 0.5 and variance at most
        :meth:`surface_variance`, as in the pictures), else every known cell."""
        from .io.export import write_cells

        cells, p = self.known_cells()
        keep = (p > 0.5) & (cells.var <= self.surface_variance()) if occupied_only else slice(None)
        return write_cells(path, cells.xyz[keep], p[keep], cells.var[keep])
