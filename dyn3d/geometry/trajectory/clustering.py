"""Deterministic K-means and rotation averaging: the cluster centres of the shared smooth path."""

from __future__ import annotations

from typing import Any

import numpy as np
from torch import Tensor

from ..se3 import as_array

__all__ = ["kmeans", "chordal_mean"]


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
    R = as_array(R, "R", (3, 3)).reshape(-1, 3, 3)
    U, _, Vt = np.linalg.svd(R.mean(0))
    S = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt)) or 1.0])
    return U @ S @ Vt
