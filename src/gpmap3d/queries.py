"""The query and sensor methods of :class:`~gpmap3d.GPMap`, as one mixin (issue 14).

- :meth:`Queries.field` — the continuous field (:func:`gpmap3d.field.field`);
- :meth:`Queries.cast_ray`, :meth:`Queries.ray_caster` — ray casts
  (:mod:`gpmap3d.raycast`);
- :meth:`Queries.integrate_depth` — depth images
  (:func:`gpmap3d.sensors.depth.integrate_depth`).

The functions use a map only through its blocks, grid and thresholds; this mixin makes
them methods.
"""

from __future__ import annotations

import numpy as np

from .exceptions import InputError
from .field import field
from .raycast import RayCaster, cast_ray
from .sensors.depth import integrate_depth
from .types import FieldSample, Prediction, RayHits

__all__ = ["Queries"]


class Queries:
    """Mixin of :class:`~gpmap3d.GPMap`: ``query``, ``block_information``, ``field``,
    ``cast_ray``, ``ray_caster`` and ``integrate_depth``."""

    def query(self, xyz) -> Prediction:
        """Alias of :meth:`~gpmap3d.GPMap.predict`."""
        return self.predict(xyz)

    def block_information(self, key) -> tuple[np.ndarray, np.ndarray]:
        """Information vector ξ (m³,) and matrix Λ (m³, m³) of one block (``update="block"``)."""
        if self.update_mode != "block":
            raise InputError("block_information() needs a map built with update='block'")
        return self._blocks.information(key)

    def field(self, xyz, *, interpolation: str = "cubic") -> FieldSample:
        """The continuous field at points ``xyz (M, 3)``, metres: interpolated mean,
        variance, gradient and whether each point is observed
        (:func:`gpmap3d.field.field`; ``interpolation`` "cubic" (default, C¹) or
        "linear")."""
        return field(self, xyz, interpolation=interpolation)

    def cast_ray(
        self,
        origins,
        directions,
        max_range=None,
        *,
        variance_threshold: float | str | None = "auto",
        step: float | None = None,
        interpolation: str = "linear",
    ) -> RayHits:
        """First crossing of the surface by each ray, in observed space: ``hit``,
        ``distance``, ``point``, outward ``normal`` and ``variance`` there
        (:func:`gpmap3d.raycast.cast_ray`). For many batches through one map, build a
        snapshot once with :meth:`ray_caster`."""
        return cast_ray(
            self,
            origins,
            directions,
            max_range,
            variance_threshold=variance_threshold,
            step=step,
            interpolation=interpolation,
        )

    def ray_caster(self, variance_threshold: float | str | None = "auto") -> RayCaster:
        """A :class:`~gpmap3d.raycast.RayCaster`: a snapshot of the map for many casts
        (it does not follow later updates)."""
        return RayCaster(self, variance_threshold)

    def integrate_depth(
        self,
        depth,
        K,
        T_wc,
        *,
        depth_scale: float = 1000.0,
        max_range: float | None = None,
        stride: int = 1,
    ):
        """Fuse one depth image into the map; returns ``self``
        (:func:`gpmap3d.sensors.depth.integrate_depth`).

        ``depth`` (H, W) raw depth along the optical axis (``depth / depth_scale``
        metres; 0 or non-finite = no return), ``K`` 3×3 pinhole intrinsics, ``T_wc`` 4×4
        camera-to-world (OpenCV frame: x right, y down, z forward); ``max_range`` drops
        returns farther from the camera (metres), ``stride`` keeps every N-th row and
        column."""
        return integrate_depth(
            self, depth, K, T_wc, depth_scale=depth_scale, max_range=max_range, stride=stride
        )
