"""The paper's five counterfactual camera trajectories, re-timing, and trajectory file formats.

Per scene (spec geometry.md §5, 30 fps):

========== ====== ========================================================================
fast         150  the shared smooth path (K-means over capture centres + splines), 5 s
smooth       450  the same path, 15 s
slow         900  the same path, 30 s
rotation     120  a 360° in-place turn 0.1 m above the scene centre, 4 s
translation  120  a straight move over 35 % of the scene depth toward the centre, 4 s
========== ====== ========================================================================

The shared path interpolates positions and orientations separately (R³ × SO(3)): a natural cubic
spline for positions, scipy's C² ``RotationSpline`` for orientations, both on the chord-length
parameter of the ordered cluster centres — never SE(3) screw interpolation, which bends straight
segments. Frames are placed at equal **arc length**, so each video moves at constant speed and the
three timings differ only in temporal sampling of the identical spatial path.

All poses are camera-to-world, OpenCV axes, in the metric z-up world frame, float64.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from .se3 import opencv_to_opengl, opengl_to_opencv, validate_poses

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
    "translation",
    "counterfactual_trajectories",
    "save_camera_path",
    "load_camera_path",
    "save_poses_json",
    "load_poses_json",
]

#: Frame counts of the five trajectory types at 30 fps (the paper's).
TRAJECTORY_FRAMES: dict[str, int] = {
    "fast": 150,
    "smooth": 450,
    "slow": 900,
    "rotation": 120,
    "translation": 120,
}

_F64 = torch.float64


def _np(x: Any, name: str, shape_tail: tuple[int, ...]) -> np.ndarray:
    if isinstance(x, Tensor):
        x = x.detach().cpu().numpy()
    try:
        a = np.asarray(x, dtype=np.float64)
    except Exception as exc:  # noqa: BLE001
        raise ValueError(f"{name}: not a numeric array: {exc}") from exc
    if a.ndim < len(shape_tail) or tuple(a.shape[a.ndim - len(shape_tail) :]) != shape_tail:
        raise ValueError(f"{name}: expected shape [..., {', '.join(map(str, shape_tail))}], got {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"{name}: contains NaN or Inf")
    return a


def _pose_np(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    n = R.shape[0]
    M = np.zeros((n, 4, 4))
    M[:, :3, :3] = R
    M[:, :3, 3] = t
    M[:, 3, 3] = 1.0
    return M


# --------------------------------------------------------------------------------------------------
# K-means and rotation averaging
# --------------------------------------------------------------------------------------------------


def kmeans(points: Any, num_clusters: int, *, max_iter: int = 100) -> tuple[np.ndarray, np.ndarray]:
    """Deterministic Lloyd's K-means in float64 (no RNG anywhere).

    Initialisation: farthest-point seeding starting from ``points[0]``. Iterate until the assignment
    is stable or ``max_iter`` iterations; an empty cluster is re-seeded with the point farthest from
    its nearest centre. Ties in assignment go to the lower centre index.

    Args:
        points: ``[M, D]``.
        num_clusters: ``K ≥ 1``; clipped to the number of distinct points.

    Returns:
        ``(centres [K, D], labels [M])``.

    Example:
        >>> pts = np.array([[0.0, 0], [0.1, 0], [5, 5], [5.1, 5]])
        >>> c, lab = kmeans(pts, 2)
        >>> lab.tolist()
        [0, 0, 1, 1]
    """
    X = np.asarray(points.detach().cpu() if isinstance(points, Tensor) else points, dtype=np.float64)
    if X.ndim != 2 or len(X) == 0 or not np.isfinite(X).all():
        raise ValueError(f"points: expected a non-empty, finite [M, D] array, got shape {X.shape}")
    if num_clusters < 1:
        raise ValueError(f"num_clusters must be >= 1, got {num_clusters}")
    K = min(int(num_clusters), len(np.unique(X, axis=0)))
    centres = [X[0]]
    d2 = ((X - X[0]) ** 2).sum(1)
    for _ in range(1, K):
        i = int(np.argmax(d2))
        centres.append(X[i])
        d2 = np.minimum(d2, ((X - X[i]) ** 2).sum(1))
    C = np.stack(centres)
    labels = np.full(len(X), -1)
    for _ in range(max_iter):
        D = ((X[:, None, :] - C[None]) ** 2).sum(-1)
        new = np.argmin(D, axis=1)
        for c in range(K):
            if not np.any(new == c):  # empty: re-seed with the worst-served point
                far = int(np.argmax(D[np.arange(len(X)), new]))
                new[far] = c
                C[c] = X[far]
        if np.array_equal(new, labels):
            break
        labels = new
        for c in range(K):
            C[c] = X[labels == c].mean(0)
    return C, labels


def chordal_mean(R: Any) -> np.ndarray:
    """Chordal L2 mean of rotations: the SVD projection of their mean matrix onto SO(3).

    Equal to the quaternion eigen-mean (scipy ``Rotation.mean``, kornia ``average_quaternions``).

    Args:
        R: ``[M, 3, 3]``.

    Returns:
        ``[3, 3]``.

    Example:
        >>> chordal_mean(np.stack([np.eye(3), np.eye(3)])).round(6).tolist()
        [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    """
    R = _np(R, "R", (3, 3)).reshape(-1, 3, 3)
    U, _, Vt = np.linalg.svd(R.mean(0))
    S = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt)) or 1.0])
    return U @ S @ Vt


# --------------------------------------------------------------------------------------------------
# The shared smooth path
# --------------------------------------------------------------------------------------------------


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
        return _pose_np(self.rotations(u), self.positions(u))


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

    C = _np(capture_c2w, "capture_c2w", (4, 4))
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
    return _pose_np(rots, pos)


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
        C = _np(path, "path", (4, 4))
        if C.ndim != 3 or len(C) == 0:
            raise ValueError(f"path: expected a SmoothPath or non-empty [M, 4, 4] poses, got {C.shape}")
        validate_poses(torch.from_numpy(C), name="path")
        out = _slerp_polyline(C, n) if n > 1 else C[:1].copy()
    return torch.from_numpy(np.ascontiguousarray(out))


# --------------------------------------------------------------------------------------------------
# Rotation and translation trajectories
# --------------------------------------------------------------------------------------------------


def heading_rotation(psi: Any) -> Tensor:
    """OpenCV camera-to-world rotation with a horizontal optical axis at heading ``ψ`` (radians).

    Columns (x, y, z camera axes in the z-up world): ``x = (sin ψ, −cos ψ, 0)``, ``y = (0, 0, −1)``
    (image down = world down), ``z = (cos ψ, sin ψ, 0)``; det = +1, pitch 0, roll 0. ``ψ`` is
    counter-clockwise from world +x seen from above.

    Args:
        psi: headings ``[...]``.

    Returns:
        ``[..., 3, 3]`` float64.

    Example:
        >>> heading_rotation(0.0)[:, 2]  # optical axis along world +x
        tensor([1., 0., 0.], dtype=torch.float64)
    """
    psi = torch.as_tensor(psi, dtype=_F64)
    s, c = torch.sin(psi), torch.cos(psi)
    z0 = torch.zeros_like(psi)
    x = torch.stack([s, -c, z0], -1)
    y = torch.stack([z0, z0, -torch.ones_like(psi)], -1)
    z = torch.stack([c, s, z0], -1)
    return torch.stack([x, y, z], -1)


def heading_of(R: Any) -> float:
    """Heading (radians) of a camera rotation: its optical axis projected onto the floor.

    Returns 0.0 when the optical axis is (nearly) vertical.

    Example:
        >>> round(heading_of(heading_rotation(1.25)), 12)
        1.25
    """
    R = _np(R, "R", (3, 3))
    zx, zy = float(R[0, 2]), float(R[1, 2])
    if math.hypot(zx, zy) < 1e-6:
        return 0.0
    return math.atan2(zy, zx)


def rotation_in_place(
    center: Any,
    *,
    num_frames: int = 120,
    height: float = 0.1,
    yaw0: float = 0.0,
    turns: float = 1.0,
) -> Tensor:
    """A 360° in-place turn (spec geometry.md §5.4).

    Position ``center + (0, 0, height)``, exactly constant (SE(3)-FPS divides by D_max = 1e-6 for a
    static camera, so even 1e-7 m of jitter would matter). Heading ``yaw0 + 2π·turns·i/(N−1)``,
    counter-clockwise from above (positive about world +z), pitch and roll 0; the full turn is
    completed at the last frame.

    Args:
        center: scene centre ``[3]`` (world, m).
        num_frames: N (120).
        height: offset above the centre (0.1 m).
        yaw0: first heading (radians), e.g. :func:`heading_of` the smooth path's first frame.
        turns: number of full turns (1).

    Returns:
        ``[N, 4, 4]`` float64.

    Example:
        >>> from dyn3d.geometry import trajectory_stats
        >>> st = trajectory_stats(rotation_in_place([1.0, 2.0, 1.5]))
        >>> st.as_motion_truth()["rotation_angle"], st.path_length.item()
        (360.0, 0.0)
    """
    c = _np(center, "center", (3,)).reshape(3)
    if isinstance(num_frames, bool) or not isinstance(num_frames, (int, np.integer)) or num_frames < 2:
        raise ValueError(f"num_frames must be an integer >= 2, got {num_frames!r}")
    i = torch.arange(num_frames, dtype=_F64)
    psi = yaw0 + 2.0 * math.pi * turns * i / (num_frames - 1)
    R = heading_rotation(psi)
    t = torch.tensor(c + np.array([0.0, 0.0, height]), dtype=_F64).expand(num_frames, 3)
    M = torch.zeros(num_frames, 4, 4, dtype=_F64)
    M[:, :3, :3] = R
    M[:, :3, 3] = t
    M[:, 3, 3] = 1.0
    return M


def translation(
    start: Any,
    center: Any,
    scene_points: Any,
    *,
    num_frames: int = 120,
    fraction: float = 0.35,
    fallback_heading: float = 0.0,
    min_offset: float = 0.1,
) -> Tensor:
    """A straight translation toward the scene centre with a fixed view (spec geometry.md §5.5).

    Direction ``d`` = horizontal unit vector from ``start`` toward ``center`` (``fallback_heading`` if
    they are closer than ``min_offset`` horizontally). Spatial depth ``D`` = extent of
    ``scene_points`` along ``d`` (``max(v·d) − min(v·d)``); length ``L = fraction·D``. Positions
    ``start + L·(i/(N−1))·d``; orientation constant, optical axis along ``d``, pitch and roll 0.

    Args:
        start: first position ``[3]`` (the smooth path's first position).
        center: scene centre ``[3]``.
        scene_points: mesh vertices ``[P, 3]``, or the 8 corners of the scene's bounding box.
        num_frames: N (120). fraction: 0.35. fallback_heading: radians. min_offset: 0.1 m.

    Returns:
        ``[N, 4, 4]`` float64.

    Example:
        >>> box = np.array([[x, y, z] for x in (0, 4) for y in (0, 2) for z in (0, 3)], float)
        >>> c2w = translation([0.0, 1.0, 1.5], [2.0, 1.0, 1.5], box)
        >>> c2w[-1, :3, 3].tolist(), c2w[0, :3, 2].tolist()
        ([1.4, 1.0, 1.5], [1.0, 0.0, 0.0])
    """
    p0 = _np(start, "start", (3,)).reshape(3)
    c = _np(center, "center", (3,)).reshape(3)
    V = _np(scene_points, "scene_points", (3,)).reshape(-1, 3)
    if len(V) == 0:
        raise ValueError("scene_points: empty")
    if isinstance(num_frames, bool) or not isinstance(num_frames, (int, np.integer)) or num_frames < 2:
        raise ValueError(f"num_frames must be an integer >= 2, got {num_frames!r}")
    if not 0.0 <= fraction:
        raise ValueError(f"fraction must be >= 0, got {fraction}")
    dxy = c[:2] - p0[:2]
    if np.hypot(*dxy) < min_offset:
        psi = float(fallback_heading)
    else:
        psi = math.atan2(dxy[1], dxy[0])
    d = np.array([math.cos(psi), math.sin(psi), 0.0])
    proj = V @ d
    L = fraction * float(proj.max() - proj.min())
    s = np.arange(num_frames, dtype=np.float64) / (num_frames - 1)
    pos = p0 + (L * s)[:, None] * d
    R = heading_rotation(torch.tensor(psi, dtype=_F64)).numpy()
    return torch.from_numpy(_pose_np(np.broadcast_to(R, (num_frames, 3, 3)), pos))


def _aabb_corners(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])


def _clearance(tree: Any, positions: np.ndarray) -> float:
    return float(tree.query(positions, k=1)[0].min())


def counterfactual_trajectories(
    capture_c2w: Any,
    scene_min: Any,
    scene_max: Any,
    *,
    fps: float = 30.0,
    seed: int = 0,
    num_clusters: int = 8,
    vertices: Any = None,
    min_clearance: float = 0.2,
    frames: Mapping[str, int] | None = None,
    info: dict[str, Any] | None = None,
) -> dict[str, Tensor]:
    """The five counterfactual trajectories of a scene: fast, smooth, slow, rotation, translation.

    fast / smooth / slow = :func:`retime` of one :func:`smooth_path` through the capture poses at
    150 / 450 / 900 frames; rotation = :func:`rotation_in_place` at the centre of the scene box
    (heading starting at the smooth path's first heading); translation = :func:`translation` from the
    smooth path's first position toward the centre, 35 % of the scene depth along that direction.
    The construction is deterministic: ``seed`` does not change any pose (nothing is random); it is
    accepted so callers can pass one seed through a whole build and record it.

    With mesh ``vertices`` the safety checks of spec §5.3 step 6 and §5.5 run: if the smooth path
    passes closer than ``min_clearance`` to a vertex it is rebuilt with K − 1 clusters (down to 2;
    the attempt with the largest clearance wins if none passes); if the translation segment does, it
    restarts from the smooth-path pose at 10 %, 20 %, … of its length. What happened is written into
    ``info`` (if a dict is given): ``num_clusters``, ``path_clearance_m``, ``translation_start_fraction``,
    ``translation_clearance_m``, ``depth_source``, ``seed``.

    Args:
        capture_c2w: capture poses ``[M, 4, 4]`` (OpenCV c2w, world metric, z up), capture order,
            blurry frames removed.
        scene_min, scene_max: the mesh's axis-aligned bounds ``[3]``; their centre is the scene centre.
        fps: frame rate (30). The frame counts are fixed by the paper; ``fps`` only documents the
            timing (a different fps changes durations, not poses).
        seed: recorded, unused (see above).
        num_clusters: K of the smooth path (8).
        vertices: optional mesh vertices ``[P, 3]``: exact depth along the translation direction and
            the clearance checks; without them the 8 corners of the bounds give the depth (a slight
            overestimate for rotated rooms) and no clearance check runs.
        min_clearance: metres (0.2).
        frames: override of :data:`TRAJECTORY_FRAMES`.
        info: optional dict that receives the construction record.

    Returns:
        ``{"fast", "smooth", "slow", "rotation", "translation"}`` → ``[N, 4, 4]`` float64 tensors.

    Example:
        >>> a = np.linspace(0, np.pi, 60)
        >>> cap = np.tile(np.eye(4), (60, 1, 1))
        >>> cap[:, :3, :3] = heading_rotation(torch.tensor(a)).numpy()
        >>> cap[:, :3, 3] = np.stack([2 + np.cos(a), 2 + np.sin(a), np.full(60, 1.4)], -1)
        >>> trajs = counterfactual_trajectories(cap, [0, 0, 0], [4, 4, 2.8])
        >>> {k: v.shape[0] for k, v in trajs.items()}
        {'fast': 150, 'smooth': 450, 'slow': 900, 'rotation': 120, 'translation': 120}
    """
    lo = _np(scene_min, "scene_min", (3,)).reshape(3)
    hi = _np(scene_max, "scene_max", (3,)).reshape(3)
    if np.any(hi < lo):
        raise ValueError(f"scene_max {hi.tolist()} is below scene_min {lo.tolist()}")
    if not (isinstance(fps, (int, float)) and fps > 0):
        raise ValueError(f"fps must be positive, got {fps!r}")
    counts = dict(TRAJECTORY_FRAMES)
    if frames:
        counts.update({str(k): int(v) for k, v in frames.items()})
    center = (lo + hi) / 2
    record: dict[str, Any] = {"seed": int(seed), "depth_source": "aabb" if vertices is None else "vertices"}
    tree = None
    if vertices is not None:
        from scipy.spatial import cKDTree

        V = _np(vertices, "vertices", (3,)).reshape(-1, 3)
        if len(V) == 0:
            raise ValueError("vertices: empty")
        tree = cKDTree(V)
    path = smooth_path(capture_c2w, num_clusters=num_clusters)
    if tree is not None:
        best = (_clearance(tree, path.positions(path.u_grid[::10])), path)
        kk = path.num_clusters
        while best[0] < min_clearance and kk > 2:
            kk -= 1
            cand = smooth_path(capture_c2w, num_clusters=kk)
            c = _clearance(tree, cand.positions(cand.u_grid[::10]))
            if c > best[0]:
                best = (c, cand)
        record["path_clearance_m"] = best[0]
        path = best[1]
    record["num_clusters"] = path.num_clusters
    out: dict[str, Tensor] = {name: retime(path, counts[name]) for name in ("fast", "smooth", "slow")}
    first = out["fast"][0].numpy()
    psi0 = heading_of(first[:3, :3])
    out["rotation"] = rotation_in_place(center, num_frames=counts["rotation"], yaw0=psi0)
    pts = _aabb_corners(lo, hi) if vertices is None else V
    tr = translation(first[:3, 3], center, pts, num_frames=counts["translation"], fallback_heading=psi0)
    record["translation_start_fraction"] = 0.0
    if tree is not None:
        best_t = (_clearance(tree, tr[:, :3, 3].numpy()), tr, 0.0)
        for frac in np.arange(1, 10) / 10.0:
            if best_t[0] >= min_clearance:
                break
            start = path.poses(path.u_at_arclength(np.array([frac * path.length])))[0]
            cand = translation(start[:3, 3], center, pts, num_frames=counts["translation"],
                               fallback_heading=heading_of(start[:3, :3]))  # fmt: skip
            c = _clearance(tree, cand[:, :3, 3].numpy())
            if c > best_t[0]:
                best_t = (c, cand, float(frac))
        record["translation_clearance_m"], tr, record["translation_start_fraction"] = best_t
    out["translation"] = tr
    if info is not None:
        info.update(record)
    return out


# --------------------------------------------------------------------------------------------------
# File formats
# --------------------------------------------------------------------------------------------------


def _atomic_write_json(path: str | Path, obj: Any) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w") as f:
        json.dump(obj, f, indent=1)
        f.write("\n")
    os.replace(tmp, path)


def _transform_3x4(transform: Any) -> np.ndarray:
    if transform is None:
        return np.concatenate([np.eye(3), np.zeros((3, 1))], 1)
    T = _np(transform, "transform", (4,))
    if T.shape == (4, 4):
        T = T[:3]
    if T.shape != (3, 4):
        raise ValueError(f"transform: expected a 3x4 (or 4x4) matrix, got shape {T.shape}")
    return T


def save_camera_path(
    path: str | Path,
    c2w: Any,
    *,
    width: int,
    height: int,
    fy: float | None = None,
    fov_deg: float | None = None,
    fps: float = 30.0,
    transform: Any = None,
    scale: float = 1.0,
) -> dict[str, Any]:
    """Write a nerfstudio ``camera_path.json`` (for ``ns-render camera-path``) from dyn3d poses.

    Each pose (world, OpenCV c2w) becomes ``c2w_gl = c2w·F``, then moves into the trained model's
    normalised frame: ``c2w_ns[:3, :4] = transform @ c2w_gl``, ``c2w_ns[:3, 3] *= scale`` (the
    ``transform`` and ``scale`` of ``dataparser_transforms.json``), flattened row-major. The format
    has a single vertical ``fov`` and a centred principal point, so ``fx ≠ fy`` or an off-centre
    ``cx, cy`` cannot be expressed: this export is for viewing in nerfstudio.

    Args:
        path: output file.
        c2w: ``[N, 4, 4]``.
        width, height: render size (pixels).
        fy: vertical focal length (pixels); or give ``fov_deg`` (vertical field of view) directly.
        fps: frame rate; ``seconds = N / fps``.
        transform: 3×4 (or 4×4) dataparser transform; identity if None.
        scale: dataparser scale.

    Returns:
        the written dict.
    """
    C = _np(c2w, "c2w", (4, 4)).reshape(-1, 4, 4)
    validate_poses(torch.from_numpy(C), name="c2w")
    if (fy is None) == (fov_deg is None):
        raise ValueError("give exactly one of fy (pixels) and fov_deg (vertical, degrees)")
    if width <= 0 or height <= 0:
        raise ValueError(f"width and height must be positive, got {width}, {height}")
    if fov_deg is None:
        if fy <= 0:
            raise ValueError(f"fy must be positive, got {fy}")
        fov_deg = math.degrees(2.0 * math.atan((height / 2.0) / fy))
    if not 0 < fov_deg < 180:
        raise ValueError(f"fov_deg must be in (0, 180), got {fov_deg}")
    T = _transform_3x4(transform)
    gl = opencv_to_opengl(torch.from_numpy(C)).numpy()
    ns = np.einsum("ij,njk->nik", T, gl)  # [N, 3, 4]
    ns[:, :, 3] *= scale
    frames = []
    for m in ns:
        full = np.concatenate([m, [[0.0, 0.0, 0.0, 1.0]]], 0)
        frames.append({"camera_to_world": full.reshape(-1).tolist(), "fov": float(fov_deg),
                       "aspect": width / height})  # fmt: skip
    obj = {
        "camera_type": "perspective",
        "render_height": int(height),
        "render_width": int(width),
        "seconds": len(C) / float(fps),
        "fps": float(fps),
        "camera_path": frames,
    }
    _atomic_write_json(path, obj)
    return obj


def load_camera_path(
    path: str | Path, *, transform: Any = None, scale: float = 1.0
) -> dict[str, Any]:
    """Read a nerfstudio ``camera_path.json`` back into dyn3d poses (inverse of :func:`save_camera_path`).

    Args:
        path: the file.
        transform, scale: the dataparser normalisation to undo (identity / 1 if the file's poses
            are already in the world frame).

    Returns:
        ``{"c2w": [N, 4, 4] float64 tensor (world, OpenCV), "fov_deg": [N] tensor, "aspect": [N],
        "width", "height", "seconds", "fps", "camera_type"}``.

    Raises:
        ValueError: naming the file and the missing / malformed field.
    """
    p = Path(path)
    try:
        data = json.loads(p.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"{p}: cannot read camera path: {exc}") from exc
    for key in ("camera_path", "render_height", "render_width", "seconds"):
        if key not in data:
            raise ValueError(f"{p}: missing field {key!r}")
    frames = data["camera_path"]
    if not isinstance(frames, list) or not frames:
        raise ValueError(f"{p}: field 'camera_path' must be a non-empty list")
    mats, fovs, aspects = [], [], []
    for i, f in enumerate(frames):
        m = f.get("camera_to_world") if isinstance(f, dict) else None
        if m is None or len(m) != 16:
            raise ValueError(f"{p}: camera_path[{i}].camera_to_world must be 16 numbers, got {m!r}")
        mats.append(np.asarray(m, dtype=np.float64).reshape(4, 4))
        fovs.append(float(f.get("fov", data.get("default_fov", float("nan")))))
        aspects.append(float(f.get("aspect", data["render_width"] / data["render_height"])))
    ns = np.stack(mats)
    T = _transform_3x4(transform)
    A, b = T[:, :3], T[:, 3]
    A_inv = np.linalg.inv(A)
    t_gl = np.einsum("ij,nj->ni", A_inv, ns[:, :3, 3] / scale - b)
    R_gl = np.einsum("ij,njk->nik", A_inv, ns[:, :3, :3])
    gl = _pose_np(R_gl, t_gl)
    c2w = opengl_to_opencv(torch.from_numpy(gl))
    validate_poses(c2w, name=f"{p}: camera_path")
    fps = data.get("fps")
    return {
        "c2w": c2w,
        "fov_deg": torch.tensor(fovs, dtype=_F64),
        "aspect": torch.tensor(aspects, dtype=_F64),
        "width": int(data["render_width"]),
        "height": int(data["render_height"]),
        "seconds": float(data["seconds"]),
        "fps": float(fps) if fps is not None else len(frames) / float(data["seconds"]),
        "camera_type": data.get("camera_type", "perspective"),
    }


def save_poses_json(
    path: str | Path,
    c2w: Any,
    *,
    fps: float = 30.0,
    width: int | None = None,
    height: int | None = None,
    intrinsics: Mapping[str, float] | None = None,
    trajectory_type: str | None = None,
    generator: Mapping[str, Any] | None = None,
    extra: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """Write the per-video pose file ``video_<traj>.json`` (spec geometry.md §5.6, decision D9).

    The authors' layout — top-level ``frames``, each ``{"camera_to_world": 4×4 nested list}``, pose
    ``i`` ↔ video frame ``i`` — plus dyn3d's fields: ``frame: "scannetpp_world"``,
    ``camera_axes: "opencv"``, ``units: "m"``, ``fps``, ``width``, ``height``,
    ``intrinsics {fx, fy, cx, cy}``, ``trajectory_type``, ``generator``. Floats are written with
    Python's shortest round-trip repr, so reading back gives bit-identical float64 poses; the file is
    written atomically (temporary file + rename).

    Example:
        >>> import tempfile, os
        >>> c2w = rotation_in_place([0.0, 0.0, 1.0], num_frames=5)
        >>> f = os.path.join(tempfile.mkdtemp(), "video_rotation.json")
        >>> _ = save_poses_json(f, c2w, trajectory_type="rotation")
        >>> bool(torch.equal(load_poses_json(f)["c2w"], c2w))
        True
    """
    C = _np(c2w, "c2w", (4, 4)).reshape(-1, 4, 4)
    validate_poses(torch.from_numpy(C), name="c2w")
    obj: dict[str, Any] = {"frames": [{"camera_to_world": m.tolist()} for m in C]}
    obj.update({"frame": "scannetpp_world", "camera_axes": "opencv", "units": "m", "fps": float(fps)})
    if width is not None:
        obj["width"] = int(width)
    if height is not None:
        obj["height"] = int(height)
    if intrinsics is not None:
        missing = {"fx", "fy", "cx", "cy"} - set(intrinsics)
        if missing:
            raise ValueError(f"intrinsics: missing {sorted(missing)}")
        obj["intrinsics"] = {k: float(intrinsics[k]) for k in ("fx", "fy", "cx", "cy")}
    if trajectory_type is not None:
        obj["trajectory_type"] = str(trajectory_type)
    if generator is not None:
        obj["generator"] = dict(generator)
    if extra:
        for k, v in extra.items():
            if k in obj:
                raise ValueError(f"extra field {k!r} would overwrite a standard field")
            obj[k] = v
    _atomic_write_json(path, obj)
    return obj


def load_poses_json(path: str | Path) -> dict[str, Any]:
    """Read a ``video_<traj>.json`` pose file (the authors' or dyn3d's, spec §5.6).

    Returns:
        the file's dict with ``"c2w"`` added: ``[N, 4, 4]`` float64 tensor (validated).

    Raises:
        ValueError: naming the file and the offending field / frame.
    """
    p = Path(path)
    try:
        data = json.loads(p.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"{p}: cannot read pose file: {exc}") from exc
    frames = data.get("frames") if isinstance(data, dict) else None
    if not isinstance(frames, list):
        raise ValueError(f"{p}: missing list field 'frames'")
    mats = []
    for i, f in enumerate(frames):
        m = f.get("camera_to_world") if isinstance(f, dict) else None
        a = np.asarray(m, dtype=np.float64) if m is not None else None
        if a is None or a.shape != (4, 4):
            raise ValueError(f"{p}: frames[{i}].camera_to_world must be a 4x4 nested list")
        mats.append(a)
    c2w = torch.from_numpy(np.stack(mats)) if mats else torch.zeros(0, 4, 4, dtype=_F64)
    validate_poses(c2w, name=f"{p}: frames")
    out = dict(data)
    out["c2w"] = c2w
    return out
