"""Sensors in: depth images (:mod:`~gpmap3d.sensors.depth`), the TUM RGB-D layout
(:mod:`~gpmap3d.sensors.tum`), folders of depth frames (:mod:`~gpmap3d.sensors.folders`)
and ROS bags (:mod:`~gpmap3d.sensors.bags`, the ``ros`` extra)."""

from .bags import BagScans, open_bag, write_bag
from .depth import check_intrinsics, check_pose, depth_points, integrate_depth
from .folders import LAYOUTS, DepthSequence, detect_layout, open_depth_folder

__all__ = [
    "LAYOUTS",
    "BagScans",
    "DepthSequence",
    "check_intrinsics",
    "check_pose",
    "depth_points",
    "detect_layout",
    "integrate_depth",
    "open_bag",
    "open_depth_folder",
    "write_bag",
]
