"""Pinhole cameras, oriented boxes, visibility, egocentric directions and distances.

Conventions: OpenCV camera axes (x right, y down, z forward); world-to-camera matrices ``w2c`` map a
world point ``X`` to camera coordinates ``p = R X + t``; pixels ``u = fx·x/z + cx``, ``v = fy·y/z + cy``
with the continuous convention of benchmark.md §4.1 (a pixel is inside iff ``0 ≤ u < W`` and
``0 ≤ v < H``).

Oriented boxes (OBB) follow ScanNet++: ``centroid [3]``, ``axes_lengths [3]`` (**full** extents) and a
rotation whose **columns** are the box axes. ScanNet++ stores the axes row-wise in
``normalizedAxes`` (9 numbers), so the rotation is ``reshape(3, 3).T`` (:func:`obb_rotation`).
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor

# The direction names are the questions' and the reward's too: one home in dyn3d.spec, re-exported.
from dyn3d.spec import DIRECTIONS_4, DIRECTIONS_8

__all__ = [
    "DIRECTIONS_8",
    "DIRECTIONS_4",
    "intrinsics_matrix",
    "project_points",
    "world_to_camera",
    "obb_rotation",
    "box_corners",
    "box_visible",
    "EgocentricDirection",
    "egocentric_direction",
    "direction_from_azimuth",
    "sector_margin_deg",
    "horizontal_distance",
    "point_box_distance",
    "centroid_distance",
    "pairwise_distances",
]

#: Corner sign pattern of :func:`box_corners`: corner ``c`` uses signs ``_CORNER_SIGNS[c]`` for the
#: three box axes (axis 0 varies slowest, like ``itertools.product([-1, 1], repeat=3)``).
_CORNER_SIGNS = (
    (-1, -1, -1),
    (-1, -1, 1),
    (-1, 1, -1),
    (-1, 1, 1),
    (1, -1, -1),
    (1, -1, 1),
    (1, 1, -1),
    (1, 1, 1),
)


def _as_float_tensor(x: Tensor | float, like: Tensor | None = None) -> Tensor:
    if isinstance(x, Tensor):
        return x if x.is_floating_point() else x.to(torch.get_default_dtype())
    dtype = like.dtype if like is not None else torch.get_default_dtype()
    device = like.device if like is not None else None
    return torch.as_tensor(x, dtype=dtype, device=device)


def intrinsics_matrix(
    fx: Tensor | float, fy: Tensor | float, cx: Tensor | float, cy: Tensor | float
) -> Tensor:
    """Pinhole intrinsics ``K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]``.

    Args:
        fx, fy, cx, cy: scalars or tensors ``[...]`` (broadcast together).

    Returns:
        ``K [..., 3, 3]`` (dtype of the first tensor argument, else the default dtype).

    Example:
        >>> intrinsics_matrix(500.0, 500.0, 320.0, 240.0)
        tensor([[500.,   0., 320.],
                [  0., 500., 240.],
                [  0.,   0.,   1.]])
    """
    like = next((v for v in (fx, fy, cx, cy) if isinstance(v, Tensor)), None)
    fx, fy, cx, cy = (_as_float_tensor(v, like) for v in (fx, fy, cx, cy))
    fx, fy, cx, cy = torch.broadcast_tensors(fx, fy, cx, cy)
    zero = torch.zeros_like(fx)
    one = torch.ones_like(fx)
    rows = [
        torch.stack([fx, zero, cx], dim=-1),
        torch.stack([zero, fy, cy], dim=-1),
        torch.stack([zero, zero, one], dim=-1),
    ]
    return torch.stack(rows, dim=-2)


def _check(x: Tensor, tail: tuple[int, ...], name: str, shape_doc: str) -> None:
    if not isinstance(x, Tensor):
        raise ValueError(f"{name}: expected a torch.Tensor of shape {shape_doc}, got {type(x).__name__}")
    if x.ndim < len(tail) or tuple(x.shape[x.ndim - len(tail) :]) != tail:
        raise ValueError(f"{name}: expected shape {shape_doc}, got {tuple(x.shape)}")


def world_to_camera(points_world: Tensor, w2c: Tensor) -> Tensor:
    """Camera coordinates ``R X + t`` of world points.

    Args:
        points_world: ``[..., P, 3]``.
        w2c: world-to-camera matrices ``[..., 4, 4]`` (leading dims broadcast).

    Returns:
        ``[..., P, 3]`` in OpenCV camera axes.

    Example:
        >>> w2c = torch.eye(4); w2c[2, 3] = 2.0
        >>> world_to_camera(torch.zeros(1, 3), w2c)
        tensor([[0., 0., 2.]])
    """
    _check(points_world, (3,), "points_world", "[..., P, 3]")
    _check(w2c, (4, 4), "w2c", "[..., 4, 4]")
    if points_world.ndim < 2:
        raise ValueError(f"points_world: expected shape [..., P, 3], got {tuple(points_world.shape)}")
    R = w2c[..., :3, :3]
    t = w2c[..., None, :3, 3]
    return points_world @ R.transpose(-1, -2) + t


def project_points(points_world: Tensor, K: Tensor, w2c: Tensor) -> tuple[Tensor, Tensor]:
    """Pinhole projection of world points; **no culling** (test ``depth > 0`` yourself).

    Args:
        points_world: ``[..., P, 3]``.
        K: intrinsics ``[..., 3, 3]``.
        w2c: world-to-camera matrices ``[..., 4, 4]``.

    Returns:
        ``uv [..., P, 2]`` (pixels; ``inf``/``nan`` where ``depth == 0``) and ``depth [..., P]``
        (camera z, metres).

    Example:
        >>> K = intrinsics_matrix(100.0, 100.0, 50.0, 40.0)
        >>> uv, z = project_points(torch.tensor([[0.5, 0.0, 2.0]]), K, torch.eye(4))
        >>> uv, z
        (tensor([[75., 40.]]), tensor([2.]))
    """
    _check(K, (3, 3), "K", "[..., 3, 3]")
    p = world_to_camera(points_world, w2c)
    z = p[..., 2]
    x = p[..., 0] / z
    y = p[..., 1] / z
    fx = K[..., None, 0, 0]
    fy = K[..., None, 1, 1]
    cx = K[..., None, 0, 2]
    cy = K[..., None, 1, 2]
    skew = K[..., None, 0, 1]
    u = fx * x + skew * y + cx
    v = fy * y + cy
    return torch.stack([u, v], dim=-1), z


def obb_rotation(normalized_axes: Tensor) -> Tensor:
    """Rotation (box axes as columns) from ScanNet++'s row-wise ``normalizedAxes``.

    Args:
        normalized_axes: ``[..., 9]`` — axis ``i`` is ``normalized_axes[..., 3i:3i+3]``.

    Returns:
        ``[..., 3, 3]``, the transpose of the row-major reshape.

    Example:
        >>> obb_rotation(torch.tensor([0.0, 1.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, 1.0]))[:, 0]
        tensor([0., 1., 0.])
    """
    _check(normalized_axes, (9,), "normalized_axes", "[..., 9]")
    return normalized_axes.reshape(*normalized_axes.shape[:-1], 3, 3).transpose(-1, -2)


def box_corners(centroid: Tensor, axes_lengths: Tensor, rotation: Tensor) -> Tensor:
    """The 8 corners of oriented boxes: ``centroid + Σᵢ ±(lᵢ/2)·axisᵢ``.

    Corner ``c`` takes signs ``(s0, s1, s2)`` in the order of ``itertools.product([-1, 1], repeat=3)``
    (axis 0 slowest): corner 0 is ``(−, −, −)`` and corner 7 is ``(+, +, +)``.

    Args:
        centroid: ``[..., 3]``.
        axes_lengths: full extents ``[..., 3]``.
        rotation: ``[..., 3, 3]``, box axes as columns.

    Returns:
        corners ``[..., 8, 3]``.

    Example:
        >>> c = box_corners(torch.zeros(3), torch.tensor([2.0, 4.0, 6.0]), torch.eye(3))
        >>> c[0], c[7]
        (tensor([-1., -2., -3.]), tensor([1., 2., 3.]))
    """
    _check(centroid, (3,), "centroid", "[..., 3]")
    _check(axes_lengths, (3,), "axes_lengths", "[..., 3]")
    _check(rotation, (3, 3), "rotation", "[..., 3, 3]")
    signs = torch.tensor(_CORNER_SIGNS, dtype=centroid.dtype, device=centroid.device)  # [8, 3]
    local = signs * (axes_lengths[..., None, :] / 2)  # [..., 8, 3]
    return centroid[..., None, :] + local @ rotation.transpose(-1, -2)


def box_visible(
    corners: Tensor,
    K: Tensor,
    w2c: Tensor,
    width: int,
    height: int,
    *,
    min_depth: float = 0.05,
) -> Tensor:
    """Frustum visibility of boxes: visible iff **any** of the 8 corners is in front and in the image.

    A corner counts when its camera depth ``z > min_depth`` (0.05 m, benchmark.md §4.1) and its
    projection satisfies ``0 ≤ u < width`` and ``0 ≤ v < height``. Occlusion is ignored, and a large box
    whose corners all fall outside the view is reported invisible (the paper's rule).

    Args:
        corners: ``[..., 8, 3]`` world corners (from :func:`box_corners`).
        K: intrinsics ``[..., 3, 3]``.
        w2c: world-to-camera ``[..., 4, 4]``; leading dims broadcast, so ``corners[:, None]`` with
            ``w2c[None]`` gives an objects × frames table.
        width, height: image size in pixels.
        min_depth: near-plane distance in metres.

    Returns:
        bool ``[...]``.

    Example:
        >>> K = intrinsics_matrix(100.0, 100.0, 50.0, 50.0)
        >>> corners = box_corners(torch.tensor([0.0, 0.0, 3.0]), torch.ones(3), torch.eye(3))
        >>> box_visible(corners, K, torch.eye(4), 100, 100).item()
        True
        >>> box_visible(corners - torch.tensor([0.0, 0.0, 6.0]), K, torch.eye(4), 100, 100).item()
        False
    """
    _check(corners, (8, 3), "corners", "[..., 8, 3]")
    if width <= 0 or height <= 0:
        raise ValueError(f"width and height must be positive, got width={width}, height={height}")
    uv, z = project_points(corners, K, w2c)
    front = z > min_depth
    # Replace the projection of culled corners so NaN/inf never reach the comparisons.
    u = torch.where(front, uv[..., 0], torch.full_like(uv[..., 0], -1.0))
    v = torch.where(front, uv[..., 1], torch.full_like(uv[..., 1], -1.0))
    inside = front & (u >= 0) & (u < width) & (v >= 0) & (v < height)
    return inside.any(dim=-1)


class EgocentricDirection(NamedTuple):
    """Result of :func:`egocentric_direction` (D7).

    Attributes:
        azimuth_deg: ``φ = atan2(x, z)`` in degrees, ``(−180, 180]``; 0 ahead, +90 right.
        dir8: sector index into :data:`DIRECTIONS_8` (long).
        dir4: quadrant index into :data:`DIRECTIONS_4` (long).
    """

    azimuth_deg: Tensor
    dir8: Tensor
    dir4: Tensor

    @property
    def label8(self) -> str | list:
        """Sector name(s): a ``str`` for a single point, else nested lists."""
        return _labels(self.dir8, DIRECTIONS_8)

    @property
    def label4(self) -> str | list:
        """Quadrant name(s): a ``str`` for a single point, else nested lists."""
        return _labels(self.dir4, DIRECTIONS_4)


def _labels(idx: Tensor, names: tuple[str, ...]) -> str | list:
    values = idx.tolist()
    if isinstance(values, int):
        return names[values]

    def rec(v):
        return [rec(x) for x in v] if isinstance(v, list) else names[v]

    return rec(values)


def egocentric_direction(points_cam: Tensor) -> EgocentricDirection:
    """Egocentric direction of points given in a camera frame (decision D7).

    The horizontal plane is the camera x–z plane (y is ignored). ``φ = atan2(x, z)`` in degrees,
    ``φ ∈ (−180, 180]``; sector ``⌊(φ + 22.5)/45⌋ mod 8`` (half-open ``[lower, upper)``, so
    ``φ = 22.5`` is Front-Right); quadrants Front-Right ``[0, 90)``, Rear-Right ``[90, 180]``,
    Rear-Left ``(−180, −90)``, Front-Left ``[−90, 0)``. A point on the camera's vertical axis
    (``x = z = 0``) gets ``φ = 0`` (Front); callers apply the 0.3 m horizontal-distance QC margin.

    Args:
        points_cam: ``[..., 3]`` in OpenCV camera axes (e.g. :func:`world_to_camera` output, or a
            displacement vector in the first keyframe's frame for camera motion, D8).

    Returns:
        :class:`EgocentricDirection` ``(azimuth_deg [...], dir8 [...], dir4 [...])``.

    Example:
        >>> d = egocentric_direction(torch.tensor([[1.0, 0.0, 1.0], [0.0, 5.0, -1.0], [-1.0, 0.0, 0.0]]))
        >>> d.azimuth_deg
        tensor([ 45., 180., -90.])
        >>> d.label8, d.label4
        (['Front-Right', 'Rear', 'Left'], ['Front-Right', 'Rear-Right', 'Front-Left'])
    """
    _check(points_cam, (3,), "points_cam", "[..., 3]")
    x = points_cam[..., 0]
    z = points_cam[..., 2]
    phi = torch.rad2deg(torch.atan2(x, z))
    # atan2 yields −180 for (x = −0, z < 0) and may round to exactly ±180; the interval is (−180, 180].
    phi = torch.where(phi <= -180.0, torch.full_like(phi, 180.0), phi)
    dir8, dir4 = direction_from_azimuth(phi)
    return EgocentricDirection(phi, dir8, dir4)


def direction_from_azimuth(azimuth_deg: Tensor) -> tuple[Tensor, Tensor]:
    """Sector and quadrant indices (D7) of azimuths ``φ ∈ (−180, 180]`` in degrees.

    Returns:
        ``(dir8, dir4)`` long tensors indexing :data:`DIRECTIONS_8` / :data:`DIRECTIONS_4`.

    Example:
        >>> direction_from_azimuth(torch.tensor([22.5, -90.0, 180.0]))
        (tensor([1, 6, 4]), tensor([0, 3, 1]))
    """
    phi = azimuth_deg
    dir8 = torch.remainder(torch.floor((phi + 22.5) / 45.0), 8).long()
    dir4 = torch.where(
        phi >= 0,
        torch.where(phi < 90, 0, 1),
        torch.where(phi >= -90, 3, 2),
    ).long()
    return dir8, dir4


def sector_margin_deg(azimuth_deg: Tensor, num_sectors: int = 8) -> Tensor:
    """Angular distance (degrees) from ``azimuth_deg`` to the nearest sector / quadrant boundary.

    8 sectors have boundaries at ``±22.5 + 45·m``; 4 quadrants at multiples of 90°. The benchmark's
    QC drops a direction question when this is below 5°.

    Example:
        >>> sector_margin_deg(torch.tensor([0.0, 20.0, 91.0]))
        tensor([22.5000,  2.5000, 21.5000])
        >>> sector_margin_deg(torch.tensor([0.0, 20.0, 91.0]), num_sectors=4)
        tensor([ 0., 20.,  1.])
    """
    if num_sectors == 8:
        offset, width = 22.5, 45.0
    elif num_sectors == 4:
        offset, width = 0.0, 90.0
    else:
        raise ValueError(f"num_sectors must be 8 or 4, got {num_sectors}")
    r = torch.remainder(azimuth_deg - offset, width)
    return torch.minimum(r, width - r)


def horizontal_distance(points_cam: Tensor) -> Tensor:
    """Distance in the camera's horizontal x–z plane, ``sqrt(x² + z²)`` ``[...]``.

    Example:
        >>> horizontal_distance(torch.tensor([3.0, 10.0, 4.0]))
        tensor(5.)
    """
    _check(points_cam, (3,), "points_cam", "[..., 3]")
    return torch.hypot(points_cam[..., 0], points_cam[..., 2])


def point_box_distance(
    points: Tensor, centroid: Tensor, axes_lengths: Tensor, rotation: Tensor
) -> Tensor:
    """Euclidean distance from points to the closest point of oriented boxes; 0 inside.

    Used as "camera centre to closest OBB point" (``distance_closest_m``).

    Args:
        points: ``[..., 3]`` world points (e.g. camera centres ``c2w[..., :3, 3]``).
        centroid: ``[..., 3]``; axes_lengths: full extents ``[..., 3]``;
        rotation: ``[..., 3, 3]`` (box axes as columns). All broadcast together.

    Returns:
        distances ``[...]``.

    Example:
        >>> point_box_distance(torch.tensor([3.0, 0.0, 0.0]), torch.zeros(3), torch.full((3,), 2.0),
        ...                    torch.eye(3))
        tensor(2.)
    """
    _check(points, (3,), "points", "[..., 3]")
    _check(centroid, (3,), "centroid", "[..., 3]")
    _check(axes_lengths, (3,), "axes_lengths", "[..., 3]")
    _check(rotation, (3, 3), "rotation", "[..., 3, 3]")
    local = ((points - centroid)[..., None, :] @ rotation)[..., 0, :]  # Rᵀ(p − c)
    excess = (local.abs() - axes_lengths / 2).clamp(min=0)
    return torch.linalg.vector_norm(excess, dim=-1)


def centroid_distance(points: Tensor, centroids: Tensor) -> Tensor:
    """Euclidean distance ``‖p − c‖`` ``[...]`` (e.g. camera centre to object centroid).

    Example:
        >>> centroid_distance(torch.zeros(3), torch.tensor([0.0, 3.0, 4.0]))
        tensor(5.)
    """
    _check(points, (3,), "points", "[..., 3]")
    _check(centroids, (3,), "centroids", "[..., 3]")
    return torch.linalg.vector_norm(points - centroids, dim=-1)


def pairwise_distances(points: Tensor) -> Tensor:
    """Symmetric distance matrix ``[..., P, P]`` of points ``[..., P, 3]`` (inter-object distances).

    Computed from coordinate differences (not the Gram trick), so the diagonal is exactly 0 and
    nearby points keep full precision.

    Example:
        >>> pairwise_distances(torch.tensor([[0.0, 0.0, 0.0], [3.0, 4.0, 0.0]]))
        tensor([[0., 5.],
                [5., 0.]])
    """
    _check(points, (3,), "points", "[..., P, 3]")
    if points.ndim < 2:
        raise ValueError(f"points: expected shape [..., P, 3], got {tuple(points.shape)}")
    return torch.linalg.vector_norm(points[..., :, None, :] - points[..., None, :, :], dim=-1)
