"""Sensors in: depth images (:mod:`~gpmap3d.sensors.depth`), the TUM RGB-D layout
(:mod:`~gpmap3d.sensors.tum`) and folders of depth frames (:mod:`~gpmap3d.sensors.folders`)."""

from .depth import check_intrinsics, check_pose, depth_points, integrate_depth
from .folders import LAYOUTS, DepthSequence, detect_layout, open_depth_folder

__all__ = [
    "LAYOUTS",
    "DepthSequence",
    "check_intrinsics",
    "check_pose",
    "depth_points",
    "detect_layout",
    "integrate_depth",
    "open_depth_folder",
]
