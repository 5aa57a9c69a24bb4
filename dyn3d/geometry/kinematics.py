"""Kinematic statistics of camera trajectories and the motion-type / shape classifiers.

Everything is computed in **float64** over all frames of a video (spec geometry.md §6): with camera
centres ``t_0 … t_{N-1}`` and rotations ``R_0 … R_{N-1}`` (camera-to-world, OpenCV):

* path length ``L = Σ ‖t_{i+1} − t_i‖`` (m); displacement ``Δ = t_{N-1} − t_0`` (world, m);
* displacement in the first camera's frame ``R_0ᵀ Δ`` (decision D8; x right, y down, z forward);
* accumulated rotation ``Σ θ(R_i, R_{i+1})`` with the well-conditioned atan2 geodesic (degrees);
* duration ``N / fps`` (s) and average speed ``L / duration`` (m/s).
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Literal

import torch
from torch import Tensor

# The classifier thresholds live in dyn3d.spec (QC and the reward use the same ones); they are
# re-exported here because the classifiers' defaults are documented with these names.
from dyn3d.spec import (
    LOOP_MIN_LENGTH_M,
    LOOP_RATIO,
    MIN_ROTATION_DEG,
    MIN_TRANSLATION_M,
    MOTION_TRUTH_DECIMALS,
    STRAIGHT_RATIO,
    VIDEO_FPS,
    check_fps,
)

from .se3 import as_poses, geodesic_angle, validate_poses

__all__ = [
    "TrajectoryStats",
    "trajectory_stats",
    "motion_type",
    "trajectory_shape",
    "MIN_TRANSLATION_M",
    "MIN_ROTATION_DEG",
    "STRAIGHT_RATIO",
    "LOOP_RATIO",
    "LOOP_MIN_LENGTH_M",
    "MOTION_TRUTH_DECIMALS",
]


def _r(x: float) -> float:
    # "+ 0.0" turns a rounded -0.0 into 0.0 so JSON files do not carry "-0.0".
    return round(float(x), MOTION_TRUTH_DECIMALS) + 0.0


@dataclass(frozen=True)
class TrajectoryStats:
    """Kinematic statistics of one trajectory, or a batch of them (float64 tensors).

    Shapes are those of the leading dims ``[...]`` of the input poses (``[]`` for a single video),
    with a trailing ``3`` for vectors.

    Attributes:
        path_length: total path length ``L`` (m) ``[...]``.
        displacement: ``‖t_{N-1} − t_0‖`` (m) ``[...]``.
        displacement_vector: ``R_0ᵀ (t_{N-1} − t_0)``, first camera's OpenCV frame (m) ``[..., 3]``.
        displacement_vector_world: ``t_{N-1} − t_0`` in the world frame (m) ``[..., 3]``.
        rotation_angle: accumulated geodesic rotation (degrees) ``[...]``.
        average_speed: ``L / duration`` (m/s) ``[...]``.
        duration: ``N / fps`` (s) ``[...]``.
        start_position: ``t_0`` (m) ``[..., 3]``.
        end_position: ``t_{N-1}`` (m) ``[..., 3]``.
        num_frames: ``N``.
        fps: frames per second.
    """

    path_length: Tensor
    displacement: Tensor
    displacement_vector: Tensor
    displacement_vector_world: Tensor
    rotation_angle: Tensor
    average_speed: Tensor
    duration: Tensor
    start_position: Tensor
    end_position: Tensor
    num_frames: int
    fps: float

    @property
    def straightness(self) -> Tensor:
        """``‖Δ‖ / L`` (1 for a straight path; 0 where ``L = 0``)."""
        L = self.path_length
        return torch.where(L > 0, self.displacement / L.clamp(min=1e-300), torch.zeros_like(L))

    def _require_single(self, what: str) -> None:
        if self.path_length.ndim != 0:
            raise ValueError(
                f"{what} needs the statistics of one trajectory, got a batch of shape "
                f"{tuple(self.path_length.shape)}; index it first (e.g. stats[0])"
            )

    def __getitem__(self, index) -> TrajectoryStats:
        """Select trajectories from a batch (indexes every tensor field's leading dims)."""
        values = {}
        for f in fields(self):
            v = getattr(self, f.name)
            values[f.name] = v[index] if isinstance(v, Tensor) else v
        return TrajectoryStats(**values)

    def as_motion_truth(self) -> dict[str, float | list[float]]:
        """The five-field ground truth of the kinematic reward (rl.md §1.1), rounded to 6 decimals.

        Returns:
            ``{"total_distance", "displacement_distance", "displacement_vector" (3 floats, first
            camera's frame, D8), "rotation_angle" (deg), "average_speed" (m/s)}``.

        Example:
            >>> c2w = torch.eye(4, dtype=torch.float64).repeat(31, 1, 1)
            >>> c2w[:, 2, 3] = torch.linspace(0, 3, 31, dtype=torch.float64)
            >>> trajectory_stats(c2w, fps=30).as_motion_truth()  # doctest: +NORMALIZE_WHITESPACE
            {'total_distance': 3.0, 'displacement_distance': 3.0,
             'displacement_vector': [0.0, 0.0, 3.0], 'rotation_angle': 0.0, 'average_speed': 2.903226}
        """
        self._require_single("as_motion_truth()")
        return {
            "total_distance": _r(self.path_length),
            "displacement_distance": _r(self.displacement),
            "displacement_vector": [_r(v) for v in self.displacement_vector.tolist()],
            "rotation_angle": _r(self.rotation_angle),
            "average_speed": _r(self.average_speed),
        }

    def as_camera_motion(self) -> dict[str, float | list[float]]:
        """All statistics as the benchmark metadata's ``camera_motion`` dict, rounded to 6 decimals.

        Keys: the five of :meth:`as_motion_truth` plus ``displacement_vector_world``,
        ``start_position``, ``end_position``, ``duration_s``, ``num_frames``, ``fps``.
        """
        out = self.as_motion_truth()
        out["displacement_vector_world"] = [_r(v) for v in self.displacement_vector_world.tolist()]
        out["start_position"] = [_r(v) for v in self.start_position.tolist()]
        out["end_position"] = [_r(v) for v in self.end_position.tolist()]
        out["duration_s"] = _r(self.duration)
        out["num_frames"] = int(self.num_frames)
        out["fps"] = float(self.fps)
        return out


def trajectory_stats(c2w: Tensor, fps: float = VIDEO_FPS, *, validate: bool = True) -> TrajectoryStats:
    """Kinematic statistics of camera trajectories (computed in float64, without gradients).

    Args:
        c2w: camera-to-world OpenCV poses ``[..., N, 4, 4]``, ``N ≥ 1``, in the metric world frame.
        fps: frame rate (default 30, the paper's).
        validate: run :func:`~dyn3d.geometry.se3.validate_poses` first.

    Returns:
        :class:`TrajectoryStats` with fields of shape ``[...]`` (float64, on ``c2w``'s device).

    Raises:
        ValueError: wrong shape, ``N = 0``, ``fps ≤ 0`` or invalid poses.

    Example:
        >>> import math
        >>> from dyn3d.geometry import se3_exp
        >>> s = torch.linspace(0, 2 * math.pi, 721, dtype=torch.float64)
        >>> xi = torch.stack([torch.zeros_like(s)] * 5 + [s], -1)
        >>> c2w = se3_exp(xi)  # a camera spinning in place about its z axis
        >>> st = trajectory_stats(c2w)
        >>> round(st.rotation_angle.item(), 6), st.path_length.item()
        (360.0, 0.0)
    """
    c2w = as_poses(c2w, "c2w")
    fps = check_fps(fps)
    n = c2w.shape[-3]
    if n == 0:
        raise ValueError("c2w: a trajectory needs at least one frame, got N = 0")
    if validate:
        validate_poses(c2w, name="c2w")
    with torch.no_grad():
        P = c2w.detach().to(torch.float64)
        t = P[..., :3, 3]
        R = P[..., :3, :3]
        steps = torch.linalg.vector_norm(t[..., 1:, :] - t[..., :-1, :], dim=-1)
        L = steps.sum(-1)
        delta_w = t[..., -1, :] - t[..., 0, :]
        delta_c = (R[..., 0, :, :].transpose(-1, -2) @ delta_w[..., None])[..., 0]
        rot = torch.rad2deg(geodesic_angle(R[..., :-1, :, :], R[..., 1:, :, :]).sum(-1))
        duration = torch.full_like(L, n / float(fps))
        return TrajectoryStats(
            path_length=L,
            displacement=torch.linalg.vector_norm(delta_w, dim=-1),
            displacement_vector=delta_c,
            displacement_vector_world=delta_w,
            rotation_angle=rot,
            average_speed=L / duration,
            duration=duration,
            start_position=t[..., 0, :].clone(),
            end_position=t[..., -1, :].clone(),
            num_frames=int(n),
            fps=float(fps),
        )


MotionType = Literal["rotation", "translation", "mixed", "static"]
TrajectoryShape = Literal["straight", "curved", "circular", "in_place"]


def _stats_of(stats_or_c2w, fps: float) -> TrajectoryStats:
    if isinstance(stats_or_c2w, TrajectoryStats):
        return stats_or_c2w
    return trajectory_stats(stats_or_c2w, fps)


def motion_type(
    stats_or_c2w: TrajectoryStats | Tensor,
    *,
    min_translation: float = MIN_TRANSLATION_M,
    min_rotation: float = MIN_ROTATION_DEG,
    fps: float = VIDEO_FPS,
) -> MotionType:
    """Classify a trajectory as rotation-, translation-dominated or mixed (benchmark B17).

    Translation is significant iff ``path_length ≥ min_translation`` (0.5 m); rotation iff
    ``rotation_angle ≥ min_rotation`` (15°), both on the 6-decimal stored values:

    * only rotation significant → ``"rotation"``; only translation → ``"translation"``;
    * both → ``"mixed"``; neither → ``"static"`` (B17's "nearly static" option).

    Args:
        stats_or_c2w: :class:`TrajectoryStats` of one trajectory, or its poses ``[N, 4, 4]``.

    Example:
        >>> c2w = torch.eye(4, dtype=torch.float64).repeat(10, 1, 1)
        >>> c2w[:, 0, 3] = torch.linspace(0, 2, 10, dtype=torch.float64)
        >>> motion_type(c2w)
        'translation'
    """
    st = _stats_of(stats_or_c2w, fps)
    st._require_single("motion_type()")
    trans = _r(st.path_length) >= min_translation
    rot = _r(st.rotation_angle) >= min_rotation
    if trans and rot:
        return "mixed"
    if trans:
        return "translation"
    if rot:
        return "rotation"
    return "static"


def trajectory_shape(
    stats_or_c2w: TrajectoryStats | Tensor,
    *,
    min_length: float = MIN_TRANSLATION_M,
    straight_ratio: float = STRAIGHT_RATIO,
    loop_ratio: float = LOOP_RATIO,
    loop_min_length: float = LOOP_MIN_LENGTH_M,
    fps: float = VIDEO_FPS,
) -> TrajectoryShape:
    """Classify the spatial shape of a trajectory (benchmark B18), on the 6-decimal stored values.

    Checked in this order, with ``L`` the path length and ``r = ‖Δ‖ / L``:

    * ``L < min_length`` (0.5 m) → ``"in_place"`` (the ratio is meaningless; rotation videos);
    * ``r ≥ straight_ratio`` (0.9) → ``"straight"``;
    * ``r < loop_ratio`` (0.25) and ``L ≥ loop_min_length`` (2 m) → ``"circular"`` (closed loop);
    * otherwise → ``"curved"``.

    Args:
        stats_or_c2w: :class:`TrajectoryStats` of one trajectory, or its poses ``[N, 4, 4]``.

    Example:
        >>> import math
        >>> a = torch.linspace(0, 2 * math.pi, 200, dtype=torch.float64)
        >>> c2w = torch.eye(4, dtype=torch.float64).repeat(200, 1, 1)
        >>> c2w[:, 0, 3], c2w[:, 1, 3] = torch.cos(a), torch.sin(a)
        >>> trajectory_shape(c2w)
        'circular'
    """
    st = _stats_of(stats_or_c2w, fps)
    st._require_single("trajectory_shape()")
    L = _r(st.path_length)
    if L < min_length:
        return "in_place"
    ratio = _r(st.displacement) / L
    if ratio >= straight_ratio:
        return "straight"
    if ratio < loop_ratio and L >= loop_min_length:
        return "circular"
    return "curved"
