"""The capture poses of the embedded scenes: how many, and the camera of a heading.

A room and a hall walk once around an elliptic ring (:mod:`dyn3d.scenes.synthetic.layout`), a
corridor and an apartment along a polyline (:mod:`dyn3d.scenes.synthetic.kinds`); both turn a
position and a heading into an OpenCV camera-to-world with :func:`c2w_from_heading`.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["NUM_CAPTURES", "c2w_from_heading"]

#: Capture frames of a scene's walk (two of them are flagged ``is_bad``).
NUM_CAPTURES = 64


def c2w_from_heading(position: np.ndarray, yaw: float, pitch: float, roll: float) -> np.ndarray:
    """``[4, 4]`` OpenCV camera-to-world at ``position [3]`` for a heading ``yaw`` (radians about +z,
    0 = looking along +x), ``pitch`` (up positive) and ``roll``.

    Example:
        >>> c2w_from_heading(np.zeros(3), 0.0, 0.0, 0.0)[:3, 2].tolist()  # the optical axis
        [1.0, 0.0, 0.0]
    """
    z = np.array([math.cos(pitch) * math.cos(yaw), math.cos(pitch) * math.sin(yaw), math.sin(pitch)])
    x = np.array([math.sin(yaw), -math.cos(yaw), 0.0])
    y = np.cross(z, x)
    c, s = math.cos(roll), math.sin(roll)
    x, y = c * x + s * y, -s * x + c * y
    out = np.eye(4)
    out[:3, 0], out[:3, 1], out[:3, 2], out[:3, 3] = x, y, z, position
    return out
