"""Camera trajectories: the paper's five counterfactual videos of a scene and their building blocks.

* :mod:`.clustering` -- deterministic K-means and chordal rotation means;
* :mod:`.paths` -- the shared smooth path (:func:`smooth_path`) and constant-speed :func:`retime`;
* :mod:`.counterfactual` -- headings, the rotation and translation videos, and
  :func:`counterfactual_trajectories`.

Pose files (``video_<traj>.json``, nerfstudio ``camera_path.json``) are
:mod:`dyn3d.geometry.pose_files` over the formats of :mod:`dyn3d.io.poses`.
"""

from __future__ import annotations

from .clustering import chordal_mean, kmeans
from .counterfactual import (
    TRAJECTORY_FRAMES,
    counterfactual_trajectories,
    heading_of,
    heading_rotation,
    rotation_in_place,
    rotation_step_deg,
    rotation_total_deg,
    translation,
)
from .paths import SmoothPath, retime, smooth_path

__all__ = [
    "TRAJECTORY_FRAMES",
    "kmeans",
    "chordal_mean",
    "SmoothPath",
    "smooth_path",
    "retime",
    "heading_rotation",
    "heading_of",
    "rotation_in_place",
    "rotation_step_deg",
    "rotation_total_deg",
    "translation",
    "counterfactual_trajectories",
]
