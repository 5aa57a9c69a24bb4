"""SE(3)-FPS, the paper's keyframe sampler: farthest-point selection in a kinematic SE(3) distance.

The implementation reproduces the authors' script exactly (spec geometry.md §7): the distance between
frames ``i`` and ``j`` is ``d = α·min(‖tᵢ − tⱼ‖ / D_max, 1) + (1 − α)·θᵢⱼ/π`` with the
arccos-with-clip geodesic angle, ``D_max`` the 95th percentile of all pairwise camera-centre distances
(numpy's linear interpolation, :func:`~dyn3d.geometry.sampling.percentile.pairwise_distance_percentile`)
plus 1e-6, greedy farthest-point selection initialised with the first and last frame, ties to the
lowest index.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import torch
from torch import Tensor

from dyn3d.spec import NUM_KEYFRAMES, SE3FPS_ALPHA

from ..se3 import as_poses, validate_poses
from . import percentile as _percentile
from .percentile import pairwise_distance_percentile
from .protocol import check_k

__all__ = ["se3_fps", "SE3FPSSampler"]


def _fps_distances(xp: Any, coords: Any, R9: Any, j: int, d_max: float, alpha: float) -> Any:
    """``α·min(‖tᵢ−tⱼ‖/D_max, 1) + (1−α)·θᵢⱼ/π`` of every frame to frame ``j`` ``[N]``.

    ``xp`` is ``numpy`` (CPU: no per-op dispatch or thread-pool cost for these short vectors) or
    ``torch``. ``coords`` are the centres as rows ``[3, N]``; ``R9`` the row-major rotations as
    columns ``[9, N]``, so ``Σ_c R9[c]·R9[c, j] = tr(RᵢᵀRⱼ)``; θ uses the authors' arccos-with-clip
    form. The trace is accumulated entry by entry rather than with a matrix-vector product: BLAS
    kernels round different rows differently, which would break exact ties between duplicated frames.
    """
    x, y, z = coords
    dx, dy, dz = x - x[j], y - y[j], z - z[j]
    dt = xp.sqrt((dx * dx + dy * dy) + dz * dz)
    tr = R9[0] * R9[0, j]
    for c in range(1, 9):
        tr = tr + R9[c] * R9[c, j]
    theta = xp.arccos(((tr - 1.0) / 2.0).clip(-1.0, 1.0))
    return alpha * (dt / d_max).clip(None, 1.0) + (1.0 - alpha) * theta / math.pi


def se3_fps(
    c2w: Tensor,
    k: int = NUM_KEYFRAMES,
    alpha: float = SE3FPS_ALPHA,
    *,
    d_max_mode: Literal["percentile", "max"] = "percentile",
    percentile: float = 95.0,
    validate: bool = True,
) -> Tensor:
    """Kinematic-adaptive SE(3) farthest-point keyframe selection (the paper's sampler).

    Edge cases, in the authors' order: ``N = 0 → []``; ``k ≤ 1 → [0]``; ``N ≤ k → [0 … N−1]``;
    ``k = 2 → [0, N−1]``. Otherwise greedy FPS from ``{0, N−1}``: repeatedly add the frame with the
    largest distance to the selected set (ties to the lowest index). ``D_max`` = ``percentile``-th
    percentile of pairwise camera-centre distances + 1e-6 (``"max"`` mode: the maximum + 1e-6);
    ``1.0`` when there are no pairs. Computed in float64 under ``no_grad``; cost O(N²) for D_max
    (blocked, bounded memory, see :data:`DENSE_BLOCK_ELEMENTS`) plus O(N·k) distances.

    The result is invariant to a similarity transform of the world and to a fixed camera-axis flip
    (OpenCV / OpenGL poses select the same frames).

    Args:
        c2w: camera-to-world poses of **all** frames ``[N, 4, 4]`` (any float dtype, any device).
        k: number of keyframes (8 in the paper), ``k ≥ 0``.
        alpha: translation weight α (0.7 in the paper).
        d_max_mode: ``"percentile"`` (default) or ``"max"``.
        percentile: percentile of ``"percentile"`` mode (95).
        validate: check the poses with :func:`~dyn3d.geometry.se3.validate_poses`.

    Returns:
        ascending frame indices, ``LongTensor [min(k, N)]`` on ``c2w``'s device.

    Example:
        >>> c2w = torch.eye(4, dtype=torch.float64).repeat(100, 1, 1)
        >>> c2w[:, 0, 3] = torch.linspace(0, 1, 100, dtype=torch.float64) ** 2
        >>> se3_fps(c2w, k=4).tolist()
        [0, 70, 86, 99]
    """
    c2w = as_poses(c2w, "c2w", batched=False)
    k = check_k(k)
    if not (isinstance(alpha, (int, float)) and 0.0 <= alpha <= 1.0):
        raise ValueError(f"alpha must be in [0, 1], got {alpha!r}")
    if d_max_mode not in ("percentile", "max"):
        raise ValueError(f"d_max_mode must be 'percentile' or 'max', got {d_max_mode!r}")
    n = c2w.shape[0]
    device = c2w.device
    if validate:
        validate_poses(c2w, name="c2w")
    if n == 0:
        return torch.zeros(0, dtype=torch.long, device=device)
    if k <= 1:
        return torch.zeros(1, dtype=torch.long, device=device)
    if n <= k:
        return torch.arange(n, dtype=torch.long, device=device)
    if k == 2:
        return torch.tensor([0, n - 1], dtype=torch.long, device=device)
    with torch.no_grad():
        q = percentile if d_max_mode == "percentile" else 100.0
        xp: Any = np if device.type == "cpu" and _percentile._CPU_NUMPY else torch
        if xp is np:
            P = c2w.detach().to(torch.float64).numpy()
            coords = np.ascontiguousarray(P[:, :3, 3].T)
            R9 = np.ascontiguousarray(P[:, :3, :3].reshape(n, 9).T)
            d_max = pairwise_distance_percentile(np.ascontiguousarray(P[:, :3, 3]), q) + 1e-6
        else:
            P = c2w.detach().to(torch.float64)
            coords = P[:, :3, 3].T.contiguous()
            R9 = P[:, :3, :3].reshape(n, 9).T.contiguous()
            d_max = pairwise_distance_percentile(P[:, :3, 3].contiguous(), q) + 1e-6
        min_dist = xp.minimum(
            _fps_distances(xp, coords, R9, 0, d_max, alpha),
            _fps_distances(xp, coords, R9, n - 1, d_max, alpha),
        )
        min_dist[0] = -math.inf
        min_dist[n - 1] = -math.inf
        selected = [0, n - 1]
        for _ in range(k - 2):
            j = int(xp.argmax(min_dist))  # first maximal index = ties to the lowest index
            selected.append(j)
            min_dist = xp.minimum(min_dist, _fps_distances(xp, coords, R9, j, d_max, alpha))
            min_dist[j] = -math.inf
    return torch.tensor(sorted(selected), dtype=torch.long, device=device)


@dataclass(frozen=True)
class SE3FPSSampler:
    """:func:`se3_fps` as a :class:`~dyn3d.geometry.sampling.protocol.FrameSampler` (pose-only).

    Example:
        >>> c2w = torch.eye(4, dtype=torch.float64).repeat(20, 1, 1)
        >>> SE3FPSSampler()(c2w, 3)
        [0, 1, 19]
    """

    alpha: float = SE3FPS_ALPHA
    d_max_mode: Literal["percentile", "max"] = "percentile"
    percentile: float = 95.0
    name: str = "se3fps"

    def __call__(self, c2w: Tensor, k: int, *, frames: Any = None) -> list[int]:
        if c2w is None:
            raise ValueError("SE3FPSSampler needs the camera poses of every frame (c2w [N, 4, 4])")
        idx = se3_fps(c2w, k, self.alpha, d_max_mode=self.d_max_mode, percentile=self.percentile)
        return [int(i) for i in idx.tolist()]

    def candidates(self, n: int) -> list[int]:
        """Every frame: SE(3)-FPS reads poses, never images."""
        return list(range(int(n)))
