"""The paper's five counterfactual camera trajectories of a scene (spec geometry.md §5, 30 fps).

========== ====== ========================================================================
fast         150  the shared smooth path (K-means over capture centres + splines), 5 s
smooth       450  the same path, 15 s
slow         900  the same path, 30 s
rotation     120  a 360° in-place turn 0.1 m above the scene centre, 4 s (120 steps of 3°: 357°)
translation  120  a straight move over 35 % of the scene depth toward the centre, 4 s
========== ====== ========================================================================

All poses are camera-to-world, OpenCV axes, in the metric z-up world frame, float64.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
import torch
from torch import Tensor

from dyn3d.spec import (
    NONLINEAR_TRAJECTORIES,
    ROTATION_ANGLE_BINS,
    ROTATION_BIN_MARGIN_DEG,
    VIDEO_FPS,
    check_fps,
)

from ..se3 import as_array, pose_array
from .paths import retime, smooth_path

__all__ = [
    "TRAJECTORY_FRAMES",
    "heading_rotation",
    "heading_of",
    "rotation_in_place",
    "rotation_step_deg",
    "rotation_total_deg",
    "translation",
    "counterfactual_trajectories",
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
    R = as_array(R, "R", (3, 3))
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
    """A 360° in-place turn (spec geometry.md §5.4), N equal steps of 360°/N.

    Position ``center + (0, 0, height)``, exactly constant (SE(3)-FPS divides by D_max = 1e-6 for a
    static camera, so even 1e-7 m of jitter would matter). Heading ``yaw0 + 2π·turns·i/N``,
    counter-clockwise from above (positive about world +z), pitch and roll 0.

    Why ``/N`` and not ``/(N−1)``: with ``/(N−1)`` the last frame repeats the first view (B7 then
    duplicates B8 and B15 has no candidates) and the accumulated rotation lands exactly on the 360°
    bin edge. With ``/N`` the last view is one step short of the first, so "a 360° in-place
    rotation" holds to within one frame step (357° at N = 120) and the accumulated rotation stays
    :data:`~dyn3d.spec.ROTATION_BIN_MARGIN_DEG` or more away from every B3 / reward bin edge
    (checked here and again by :mod:`dyn3d.bench.qc`).

    Args:
        center: scene centre ``[3]`` (world, m).
        num_frames: N (120).
        height: offset above the centre (0.1 m).
        yaw0: first heading (radians), e.g. :func:`heading_of` the smooth path's first frame.
        turns: number of full turns (1).

    Returns:
        ``[N, 4, 4]`` float64.

    Raises:
        ValueError: the accumulated rotation ``360°·turns·(N−1)/N`` would lie within
            ``ROTATION_BIN_MARGIN_DEG`` of a bin edge (e.g. N > 360 frames for one turn).

    Example:
        >>> from dyn3d.geometry import trajectory_stats
        >>> st = trajectory_stats(rotation_in_place([1.0, 2.0, 1.5]))
        >>> st.as_motion_truth()["rotation_angle"], st.path_length.item()
        (357.0, 0.0)
    """
    c = as_array(center, "center", (3,)).reshape(3)
    if isinstance(num_frames, bool) or not isinstance(num_frames, (int, np.integer)) or num_frames < 2:
        raise ValueError(f"num_frames must be an integer >= 2, got {num_frames!r}")
    total = rotation_total_deg(int(num_frames), turns)
    gap = min(abs(total - e) for e in ROTATION_ANGLE_BINS)
    if gap < ROTATION_BIN_MARGIN_DEG:
        raise ValueError(
            f"rotation_in_place: num_frames={num_frames}, turns={turns} give {total:.3f}° of rotation, "
            f"{gap:.3f}° from a bin edge of {list(ROTATION_ANGLE_BINS)} (need >= {ROTATION_BIN_MARGIN_DEG}°)"
        )
    i = torch.arange(num_frames, dtype=_F64)
    psi = yaw0 + 2.0 * math.pi * turns * i / num_frames
    R = heading_rotation(psi)
    t = torch.tensor(c + np.array([0.0, 0.0, height]), dtype=_F64).expand(num_frames, 3)
    M = torch.zeros(num_frames, 4, 4, dtype=_F64)
    M[:, :3, :3] = R
    M[:, :3, 3] = t
    M[:, 3, 3] = 1.0
    return M


def rotation_total_deg(num_frames: int, turns: float = 1.0) -> float:
    """Accumulated rotation (degrees) of :func:`rotation_in_place`: ``360·turns·(N−1)/N``.

    Example:
        >>> rotation_total_deg(120), rotation_total_deg(120) + rotation_step_deg(120)
        (357.0, 360.0)
    """
    return 360.0 * float(turns) * (int(num_frames) - 1) / int(num_frames)


def rotation_step_deg(num_frames: int, turns: float = 1.0) -> float:
    """Heading step (degrees) between consecutive frames of :func:`rotation_in_place`: ``360·turns/N``.

    Example:
        >>> rotation_step_deg(120)
        3.0
    """
    return 360.0 * float(turns) / int(num_frames)


def translation(
    start: Any,
    center: Any,
    scene_points: Any,
    *,
    num_frames: int = 120,
    fraction: float = 0.35,
    fallback_heading: float = 0.0,
    min_offset: float = 0.1,
    view_offset: float = 0.0,
) -> Tensor:
    """A straight translation toward the scene centre with a fixed view (spec geometry.md §5.5).

    Direction ``d`` = horizontal unit vector from ``start`` toward ``center`` (``fallback_heading`` if
    they are closer than ``min_offset`` horizontally). Spatial depth ``D`` = extent of
    ``scene_points`` along ``d`` (``max(v·d) − min(v·d)``); length ``L = fraction·D``. Positions
    ``start + L·(i/(N−1))·d``; orientation constant, pitch and roll 0, optical axis at heading
    ``heading(d) + view_offset`` — along ``d`` by default (the paper's), sideways or backwards with
    an offset (the ``balanced`` profile's way to vary B2's answer; the motion is the same).

    Args:
        start: first position ``[3]`` (the smooth path's first position).
        center: scene centre ``[3]``.
        scene_points: mesh vertices ``[P, 3]``, or the 8 corners of the scene's bounding box.
        num_frames: N (120). fraction: 0.35. fallback_heading: radians. min_offset: 0.1 m.
        view_offset: heading of the optical axis relative to ``d`` (radians, counter-clockwise
            from above; 0).

    Returns:
        ``[N, 4, 4]`` float64.

    Example:
        >>> box = np.array([[x, y, z] for x in (0, 4) for y in (0, 2) for z in (0, 3)], float)
        >>> c2w = translation([0.0, 1.0, 1.5], [2.0, 1.0, 1.5], box)
        >>> c2w[-1, :3, 3].tolist(), c2w[0, :3, 2].tolist()
        ([1.4, 1.0, 1.5], [1.0, 0.0, 0.0])
        >>> side = translation([0.0, 1.0, 1.5], [2.0, 1.0, 1.5], box, view_offset=math.pi / 2)
        >>> side[-1, :3, 3].tolist(), side[0, :3, 2].round(decimals=12).tolist()  # moves +x, looks +y
        ([1.4, 1.0, 1.5], [0.0, 1.0, 0.0])
    """
    p0 = as_array(start, "start", (3,)).reshape(3)
    c = as_array(center, "center", (3,)).reshape(3)
    V = as_array(scene_points, "scene_points", (3,)).reshape(-1, 3)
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
    if not math.isfinite(float(view_offset)):
        raise ValueError(f"view_offset must be finite, got {view_offset!r}")
    R = heading_rotation(torch.tensor(psi + float(view_offset), dtype=_F64)).numpy()
    return torch.from_numpy(pose_array(np.broadcast_to(R, (num_frames, 3, 3)), pos))


def _aabb_corners(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])


def _clearance(tree: Any, positions: np.ndarray) -> float:
    return float(tree.query(positions, k=1)[0].min())


def counterfactual_trajectories(
    capture_c2w: Any,
    scene_min: Any,
    scene_max: Any,
    *,
    fps: float = VIDEO_FPS,
    seed: int = 0,
    num_clusters: int = 8,
    vertices: Any = None,
    min_clearance: float = 0.2,
    frames: Mapping[str, int] | None = None,
    translation_view_offset: float = 0.0,
    center: Any = None,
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
    ``translation_clearance_m``, ``rotation_clearance_m``, ``depth_source``, ``seed``, and
    ``infeasible``: ``{name: reason}`` for every trajectory that still comes closer than
    ``min_clearance`` to the mesh after those retries (the poses are returned anyway; a benchmark
    build leaves those videos out and reports the reason, :func:`dyn3d.bench.build.build`).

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
        translation_view_offset: the translation's view heading relative to its motion (radians, 0 =
            looking where it goes, the paper's; :func:`translation`).
        center: the point the rotation turns at and the translation heads for ``[3]``; default the
            centre of the bounds (the paper's). A capture without a mesh passes a point known to be
            free space instead (:mod:`dyn3d.scenes.captures`), since a box centre may lie in an object.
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
    lo = as_array(scene_min, "scene_min", (3,)).reshape(3)
    hi = as_array(scene_max, "scene_max", (3,)).reshape(3)
    if np.any(hi < lo):
        raise ValueError(f"scene_max {hi.tolist()} is below scene_min {lo.tolist()}")
    fps = check_fps(fps)
    counts = dict(TRAJECTORY_FRAMES)
    if frames:
        counts.update({str(k): int(v) for k, v in frames.items()})
    center = (lo + hi) / 2 if center is None else as_array(center, "center", (3,)).reshape(3)
    record: dict[str, Any] = {"seed": int(seed), "depth_source": "aabb" if vertices is None else "vertices",
                              "infeasible": {}}
    tree = None
    if vertices is not None:
        from scipy.spatial import cKDTree

        V = as_array(vertices, "vertices", (3,)).reshape(-1, 3)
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
        if best[0] < min_clearance:
            why = (f"the smooth path passes {best[0]:.3f} m from the mesh with every K from {num_clusters} down "
                   f"to {kk} (needs {min_clearance} m)")
            record["infeasible"].update({name: why for name in NONLINEAR_TRAJECTORIES})
    record["num_clusters"] = path.num_clusters
    out: dict[str, Tensor] = {name: retime(path, counts[name]) for name in NONLINEAR_TRAJECTORIES}
    first = out["fast"][0].numpy()
    psi0 = heading_of(first[:3, :3])
    out["rotation"] = rotation_in_place(center, num_frames=counts["rotation"], yaw0=psi0)
    pts = _aabb_corners(lo, hi) if vertices is None else V
    tr = translation(first[:3, 3], center, pts, num_frames=counts["translation"], fallback_heading=psi0,
                     view_offset=translation_view_offset)
    record["translation_start_fraction"] = 0.0
    if tree is not None:
        best_t = (_clearance(tree, tr[:, :3, 3].numpy()), tr, 0.0)
        for frac in np.arange(1, 10) / 10.0:
            if best_t[0] >= min_clearance:
                break
            start = path.poses(path.u_at_arclength(np.array([frac * path.length])))[0]
            cand = translation(start[:3, 3], center, pts, num_frames=counts["translation"],
                               fallback_heading=heading_of(start[:3, :3]),
                               view_offset=translation_view_offset)  # fmt: skip
            c = _clearance(tree, cand[:, :3, 3].numpy())
            if c > best_t[0]:
                best_t = (c, cand, float(frac))
        record["translation_clearance_m"], tr, record["translation_start_fraction"] = best_t
        if best_t[0] < min_clearance:
            record["infeasible"]["translation"] = (
                f"no clearance for the translation: from every start at 0-90 % of the path it passes "
                f"{best_t[0]:.3f} m from the mesh (needs {min_clearance} m)")
        rc = _clearance(tree, out["rotation"][:1, :3, 3].numpy())
        record["rotation_clearance_m"] = rc
        if rc < min_clearance:
            record["infeasible"]["rotation"] = (
                f"no clearance for the rotation: its centre is {rc:.3f} m from the mesh (needs {min_clearance} m)")
    out["translation"] = tr
    if info is not None:
        info.update(record)
    return out
