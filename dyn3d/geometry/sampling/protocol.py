"""The frame-sampler protocol: what the build and evaluation need from a keyframe sampler.

A sampler picks ``k`` keyframes of a video from the camera poses of **every** frame and, if it is
image-based, from the frames themselves. The build (:func:`dyn3d.bench.build.build`) takes a mapping
``{frame-set name: sampler}``; any object with this shape works, so users plug in their own.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np
from torch import Tensor

__all__ = ["FrameSampler", "check_k"]


@runtime_checkable
class FrameSampler(Protocol):
    """Anything that picks ``k`` keyframes of a video.

    Attributes:
        name: a short name of the sampler (the built-ins use their frame-set names).

    ``sampler(c2w, k, *, frames=None)`` receives the camera-to-world poses of every frame
    ``[N, 4, 4]`` (float64 tensor, OpenCV axes; ``N`` is the frame count) and, for image-based
    samplers, ``frames``: a video path, a folder holding every frame in name order, or a sequence
    of ``N`` BGR uint8 images ``[H, W, 3]`` (the build passes a lazy sequence that renders a frame
    when it is first read). It returns **sorted** frame indices in ``[0, N)`` as ``list[int]``, and
    raises ``ValueError`` when what it needs is missing.

    ``sampler.candidates(n)`` lists the frame indices the sampler may read from ``frames`` in a
    video of ``n`` frames (all of them for a pose-only sampler), so a caller can prepare those frames
    in one batch (the build renders them before the call).

    Example:
        >>> class EveryOther:
        ...     name = "every_other"
        ...     def __call__(self, c2w, k, *, frames=None):
        ...         return list(range(0, len(c2w), 2))[:k]
        ...     def candidates(self, n):
        ...         return list(range(n))
        >>> import torch
        >>> s = EveryOther()
        >>> isinstance(s, FrameSampler), s(torch.eye(4).repeat(9, 1, 1), 3)
        (True, [0, 2, 4])
    """

    name: str

    def __call__(self, c2w: Tensor, k: int, *, frames: Any = None) -> list[int]: ...

    def candidates(self, n: int) -> list[int]: ...


def check_k(k: Any) -> int:
    """``k`` as a non-negative Python int (the keyframe count every built-in sampler takes).

    Example:
        >>> check_k(8)
        8
    """
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)):
        raise ValueError(f"k must be an integer, got {k!r}")
    if k < 0:
        raise ValueError(f"k must be >= 0, got {k}")
    return int(k)
