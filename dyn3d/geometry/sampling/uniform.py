"""Uniform keyframes: ``k`` frames evenly spaced in frame index, first and last included."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import Tensor

from dyn3d.spec import NUM_KEYFRAMES

from .protocol import check_k

__all__ = ["uniform_frames", "UniformSampler"]


def uniform_frames(num_frames: int, k: int = NUM_KEYFRAMES) -> Tensor:
    """Uniform keyframes ``⌊i·(N−1)/(k−1) + 0.5⌋``, ``i = 0 … k−1`` (first and last included).

    Integer arithmetic (no float rounding); de-duplicated; ``N ≤ k`` → all frames; ``N = 0`` → ``[]``;
    ``k ≤ 1`` → ``[0]`` (as SE(3)-FPS).

    Example:
        >>> uniform_frames(10, 4).tolist()
        [0, 3, 6, 9]
    """
    k = check_k(k)
    if isinstance(num_frames, bool) or not isinstance(num_frames, (int, np.integer)) or num_frames < 0:
        raise ValueError(f"num_frames must be a non-negative integer, got {num_frames!r}")
    n = int(num_frames)
    if n == 0:
        return torch.zeros(0, dtype=torch.long)
    if k <= 1:
        return torch.zeros(1, dtype=torch.long)
    if n <= k:
        return torch.arange(n, dtype=torch.long)
    idx = sorted({(2 * i * (n - 1) + (k - 1)) // (2 * (k - 1)) for i in range(k)})
    return torch.tensor(idx, dtype=torch.long)


@dataclass(frozen=True)
class UniformSampler:
    """:func:`uniform_frames` as a :class:`~dyn3d.geometry.sampling.protocol.FrameSampler`: it only
    counts the poses (``len(c2w)`` frames).

    Example:
        >>> UniformSampler()(torch.eye(4).repeat(10, 1, 1), 4)
        [0, 3, 6, 9]
    """

    name: str = "uniform"

    def __call__(self, c2w: Tensor, k: int, *, frames: Any = None) -> list[int]:
        if c2w is None:
            raise ValueError("UniformSampler needs the camera poses of every frame (c2w [N, 4, 4]) to count them")
        return [int(i) for i in uniform_frames(len(c2w), k).tolist()]

    def candidates(self, n: int) -> list[int]:
        """Every frame: the uniform sampler reads no images."""
        return list(range(int(n)))
