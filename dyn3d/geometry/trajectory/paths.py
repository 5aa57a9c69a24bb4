"""The shared smooth path of the fast / smooth / slow videos, and constant-speed re-timing.

The path interpolates positions and orientations separately (R³ × SO(3)): a natural cubic spline
for positions, scipy's C² ``RotationSpline`` for orientations, both on the chord-length parameter of
the ordered cluster centres — never SE(3) screw interpolation, which bends straight segments.
:func:`retime` places frames at equal **arc length**, so each video moves at constant speed and the
three timings differ only in temporal sampling of the identical spatial path.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from torch import Tensor

from ..se3 import as_array, pose_array, validate_poses
from .clustering import chordal_mean, kmeans

__all__ = ["SmoothPath", "smooth_path", "retime"]


@dataclass
class SmoothPath:
    """A continuous camera path: position and rotation splines on ``u ∈ [0, 1]`` plus its arc length.

    Build it with :func:`smooth_path`; sample it at constant speed with :func:`retime`.

    Attributes:
        key_positions: ordered cluster centres ``[K, 3]``.
        key_rotations: their chordal-mean rotations ``[K, 3, 3]``.
        key_u: chord-length parameters ``[K]`` in ``[0, 1]``.
        u_grid, s_grid: the dense arc-length table ``S(u)`` (``≥ 20,001`` samples).
        num_clusters: K actually used.
        labels: cluster of each capture camera.
    """

    key_positions: np.ndarray
    key_rotations: np.ndarray
    key_u: np.ndarray
    u_grid: np.ndarray
    s_grid: np.ndarray
    num_clusters: int
    labels: np.ndarray = field(repr=False)
    _pos: Any = field(repr=False, default=None)
    _rot: Any = field(repr=False, default=None)

    @property
    def length(self) -> float:
        """Arc length of the position spline (m), from the dense table."""
        return float(self.s_grid[-1])

    def positions(self, u: np.ndarray) -> np.ndarray:
        """Positions ``[..., 3]`` at parameters ``u``."""
        if self._pos is None:
            return np.broadcast_to(self.key_positions[0], np.shape(u) + (3,)).copy()
        return self._pos(np.clip(u, 0.0, 1.0))

    def rotations(self, u: np.ndarray) -> np.ndarray:
        """Rotations ``[..., 3, 3]`` at parameters ``u``."""
        u = np.asarray(u, dtype=np.float64)
        if self._rot is None:
            return np.broadcast_to(self.key_rotations[0], u.shape + (3, 3)).copy()
        flat = self._rot(np.clip(u.reshape(-1), 0.0, 1.0)).as_matrix()
        return flat.reshape(u.shape + (3, 3))

    def u_at_arclength(self, s: np.ndarray) -> np.ndarray:
        """Invert ``S(u)`` by linear interpolation of the dense table."""
        if self.length == 0.0:
            return np.linspace(0.0, 1.0, np.size(s)).reshape(np.shape(s))
        return np.interp(s, self.s_grid, self.u_grid)

    def poses(self, u: np.ndarray) -> np.ndarray:
        """Camera-to-world poses ``[len(u), 4, 4]`` at parameters ``u``."""
        u = np.asarray(u, dtype=np.float64).reshape(-1)
        return pose_array(self.rotations(u), self.positions(u))


def smooth_path(
    capture_c2w: Any,
    *,
    num_clusters: int = 8,
    dense_samples: int = 20001,
    max_iter: int = 100,
) -> SmoothPath:
    """The shared smooth path of the fast / smooth / slow videos (spec geometry.md §5.3).

    1. K-means (:func:`kmeans`) on the capture camera centres, ``K = min(num_clusters, M)``;
    2. order clusters by the median capture index of their members (ties: lower cluster index);
    3. key rotation of a cluster = chordal mean of its members' rotations;
    4. ``u`` = cumulative chord length between consecutive ordered centres, normalised to [0, 1];
       positions by a natural cubic spline, rotations by scipy's ``RotationSpline``;
    5. a dense arc-length table ``S(u)`` on ``dense_samples`` values of ``u`` (for :func:`retime`).

    Args:
        capture_c2w: capture poses ``[M, 4, 4]`` in capture order (OpenCV c2w, world frame).
        num_clusters: K (8 by default).
        dense_samples: size of the arc-length table (≥ 20,001).
        max_iter: K-means iterations.

    Returns:
        :class:`SmoothPath`. With a single distinct camera position the path is that one pose.

    Example:
        >>> c2w = np.tile(np.eye(4), (40, 1, 1))
        >>> c2w[:, 0, 3] = np.linspace(0, 4, 40)
        >>> p = smooth_path(c2w)  # a straight walk gives a straight path between its end centroids
        >>> bool(abs(p.length - (p.key_positions[-1, 0] - p.key_positions[0, 0])) < 1e-9)
        True
    """
    from scipy.interpolate import CubicSpline
    from scipy.spatial.transform import Rotation, RotationSpline

    C = as_array(capture_c2w, "capture_c2w", (4, 4))
    if C.ndim != 3 or len(C) == 0:
        raise ValueError(f"capture_c2w: expected a non-empty [M, 4, 4] array, got shape {C.shape}")
    validate_poses(torch.from_numpy(C), name="capture_c2w")
    if dense_samples < 20001:
        raise ValueError(f"dense_samples must be >= 20001, got {dense_samples}")
    t = C[:, :3, 3]
    centres, labels = kmeans(t, num_clusters, max_iter=max_iter)
    K = len(centres)
    order = sorted(range(K), key=lambda c: (float(np.median(np.nonzero(labels == c)[0])), c))
    key_pos = centres[order]
    key_rot = np.stack([chordal_mean(C[labels == c, :3, :3]) for c in order])
    relabel = np.empty(K, dtype=int)
    relabel[order] = np.arange(K)
    labels = relabel[labels]
    chords = np.linalg.norm(np.diff(key_pos, axis=0), axis=1)
    if np.any(chords == 0.0):  # coincident consecutive centroids: keep the first of each run
        keep = np.concatenate([[True], chords > 0.0])
        key_pos, key_rot = key_pos[keep], key_rot[keep]
        chords = chords[chords > 0.0]
    u_grid = np.linspace(0.0, 1.0, dense_samples)
    if len(key_pos) < 2:
        return SmoothPath(key_pos[:1], key_rot[:1], np.zeros(1), u_grid, np.zeros(dense_samples), K, labels)
    key_u = np.concatenate([[0.0], np.cumsum(chords)]) / chords.sum()
    pos = CubicSpline(key_u, key_pos, bc_type="natural")
    rot = RotationSpline(key_u, Rotation.from_matrix(key_rot))
    p = pos(u_grid)
    s_grid = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    return SmoothPath(key_pos, key_rot, key_u, u_grid, s_grid, K, labels, pos, rot)


def _slerp_polyline(c2w: np.ndarray, num_frames: int) -> np.ndarray:
    from scipy.spatial.transform import Rotation, Slerp

    t = c2w[:, :3, 3]
    steps = np.linalg.norm(np.diff(t, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(steps)])
    if s[-1] == 0.0:
        # no translation: retime uniformly in frame index (keeps rotations, e.g. a spin)
        s = np.linspace(0.0, 1.0, len(t))
        keep = np.ones(len(t), dtype=bool)
    else:
        keep = np.concatenate([[True], steps > 0])  # drop zero-length steps (repeated positions)
    s_k, t_k, R_k = s[keep], t[keep], c2w[keep, :3, :3]
    target = np.linspace(0.0, s_k[-1], num_frames)
    pos = np.stack([np.interp(target, s_k, t_k[:, d]) for d in range(3)], -1)
    if len(s_k) == 1:
        rots = np.broadcast_to(R_k[0], (num_frames, 3, 3))
    else:
        rots = Slerp(s_k, Rotation.from_matrix(R_k))(target).as_matrix()
    return pose_array(rots, pos)


def retime(path: SmoothPath | Any, num_frames: int) -> Tensor:
    """Sample a path at constant speed: ``num_frames`` poses at equal arc length (spec §5.3 step 5).

    For a :class:`SmoothPath`, frame ``j`` sits at the ``u`` whose arc length is
    ``S_total·j/(N−1)`` (linear inversion of the dense table), so first and last poses are identical
    for every ``N`` and the fast / smooth / slow videos (150 / 450 / 900 frames at 30 fps) share one
    spatial path and have speeds in ratio 6 : 2 : 1.

    A pose tensor ``[M, 4, 4]`` is also accepted: it is treated as a polyline (positions linearly,
    rotations by SLERP between neighbours) and resampled at equal arc length; a path that does not
    translate is resampled uniformly in frame index.

    Args:
        path: :class:`SmoothPath` or poses ``[M, 4, 4]``.
        num_frames: ``N ≥ 1``.

    Returns:
        camera-to-world poses ``[N, 4, 4]`` (float64).

    Example:
        >>> c2w = np.tile(np.eye(4), (40, 1, 1)); c2w[:, 0, 3] = np.linspace(0, 4, 40)
        >>> p = smooth_path(c2w)
        >>> fast, slow = retime(p, 150), retime(p, 900)
        >>> bool(torch.equal(fast[-1], slow[-1])), fast.shape[0], slow.shape[0]
        (True, 150, 900)
    """
    if isinstance(num_frames, bool) or not isinstance(num_frames, (int, np.integer)) or num_frames < 1:
        raise ValueError(f"num_frames must be a positive integer, got {num_frames!r}")
    n = int(num_frames)
    if isinstance(path, SmoothPath):
        if n == 1:
            u = np.zeros(1)
        else:
            s = path.length * np.arange(n) / (n - 1)
            u = path.u_at_arclength(s)
            u[0], u[-1] = 0.0, 1.0  # exact ends, so every timing starts and stops on the same pose
        out = path.poses(u)
    else:
        C = as_array(path, "path", (4, 4))
        if C.ndim != 3 or len(C) == 0:
            raise ValueError(f"path: expected a SmoothPath or non-empty [M, 4, 4] poses, got {C.shape}")
        validate_poses(torch.from_numpy(C), name="path")
        out = _slerp_polyline(C, n) if n > 1 else C[:1].copy()
    return torch.from_numpy(np.ascontiguousarray(out))
