"""Similarity transforms ``[[s·R, t], [0, 1]]`` applied to points and camera-to-world poses.

One home for the arithmetic every capture layout needs: a layout's frames (COLMAP's, nerfstudio's
normalised one, gsplat's normalised one, dyn3d's metric world) differ by similarities, and a camera
moves with the frame while its own axes stay orthonormal.
"""

from __future__ import annotations

import numpy as np

__all__ = ["apply_to_points", "apply_to_poses", "rotation_between", "similarity_scale_of"]


def similarity_scale_of(S: np.ndarray) -> float:
    """The uniform scale s of ``S = [[s·R, t], [0, 1]]`` (cube root of the determinant).

    Example:
        >>> round(similarity_scale_of(np.diag([2.0, 2.0, 2.0, 1.0])), 12)
        2.0
    """
    return float(np.cbrt(np.linalg.det(np.asarray(S, np.float64)[:3, :3])))


def apply_to_points(S: np.ndarray, p: np.ndarray) -> np.ndarray:
    """``S·p`` for points ``[..., 3]``.

    Example:
        >>> apply_to_points(np.diag([2.0, 2.0, 2.0, 1.0]), np.ones(3)).tolist()
        [2.0, 2.0, 2.0]
    """
    S = np.asarray(S, np.float64)
    return np.asarray(p, np.float64) @ S[:3, :3].T + S[:3, 3]


def apply_to_poses(S: np.ndarray, c2w: np.ndarray) -> np.ndarray:
    """Camera-to-world poses ``[..., 4, 4]`` moved by the similarity ``S``: centres ``S·c``, axes
    rotated by ``R`` (the scale divided out, so the result is a rigid pose again).

    Example:
        >>> S = np.diag([3.0, 3.0, 3.0, 1.0]); S[:3, 3] = 1.0
        >>> c2w = np.eye(4); c2w[:3, 3] = [1.0, 2.0, 3.0]
        >>> apply_to_poses(S, c2w)[:3, 3].tolist(), bool(np.allclose(apply_to_poses(S, c2w)[:3, :3], np.eye(3)))
        ([4.0, 7.0, 10.0], True)
    """
    S = np.asarray(S, np.float64)
    out = np.array(c2w, dtype=np.float64, copy=True)
    s = similarity_scale_of(S)
    out[..., :3, :3] = (S[:3, :3] / s) @ out[..., :3, :3]
    out[..., :3, 3] = apply_to_points(S, out[..., :3, 3])
    return out


def rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation taking unit direction ``a`` onto ``b`` (Rodrigues); a half turn about
    an axis perpendicular to ``a`` when they are opposite.

    Example:
        >>> (rotation_between(np.array([0.0, -1, 0]), np.array([0.0, 0, 1])) @ [0.0, -1, 0]).round(12).tolist()
        [0.0, 0.0, 1.0]
    """
    a = np.asarray(a, np.float64) / np.linalg.norm(a)
    b = np.asarray(b, np.float64) / np.linalg.norm(b)
    v, c = np.cross(a, b), float(a @ b)
    if c < -1.0 + 1e-12:
        perp = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
        perp /= np.linalg.norm(perp)
        return 2.0 * np.outer(perp, perp) - np.eye(3)
    vx = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    return np.eye(3) + vx + vx @ vx / (1.0 + c)
