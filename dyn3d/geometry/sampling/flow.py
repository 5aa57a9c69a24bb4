"""The optical-flow proxy: pose-free farthest-point keyframe selection with a flow distance.

The paper's "flow proxy" (spec geometry.md §8): candidate frames are compared pairwise by the
magnitude and divergence of their dense optical flow (OpenCV DIS, Farnebäck as fallback) and
selected greedily as in SE(3)-FPS. Frames are read by :func:`dyn3d.io.video.read_frames`; the
grey-scale resize the flow needs is done here, as each frame is read.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from torch import Tensor

from dyn3d.io.video import read_frames, video_frame_count
from dyn3d.spec import NUM_KEYFRAMES

from .protocol import check_k

__all__ = ["FlowFPSConfig", "flow_candidates", "flow_fps", "FlowSampler"]


@dataclass(frozen=True)
class FlowFPSConfig:
    """Constants of the optical-flow proxy sampler (the authors' defaults, spec geometry.md §8).

    Attributes:
        alpha: weight of the flow magnitude term (0.7).
        max_side: long image side after resizing, never upscaled (224 px, INTER_AREA).
        crop_ratio: central crop fraction (of height and width) for the magnitude (0.5).
        scale_percentile: percentile of the first-frame mags/divs used as scales (95).
        stride: candidate stride (1).
        max_candidates: candidate cap (96).
        method: ``"dis"`` (OpenCV DIS, preset FAST) or ``"farneback"`` (the fallback).
        symmetric: average the flows of both directions (off).
    """

    alpha: float = 0.7
    max_side: int = 224
    crop_ratio: float = 0.5
    scale_percentile: float = 95.0
    stride: int = 1
    max_candidates: int = 96
    method: Literal["dis", "farneback"] = "dis"
    symmetric: bool = False


def flow_candidates(n: int, stride: int = 1, max_candidates: int = 96) -> list[int]:
    """The frames the flow proxy compares: every ``stride``-th frame plus the last, thinned to
    ``max_candidates`` by ``round(linspace)`` (first and last kept). ``n ≤ 0`` → ``[]``.

    Example:
        >>> flow_candidates(10, 4)
        [0, 4, 8, 9]
        >>> len(flow_candidates(200)), flow_candidates(200)[-1]
        (96, 199)
    """
    if n <= 0:
        return []
    cand = list(range(0, n, stride))
    if cand[-1] != n - 1:
        cand.append(n - 1)
    if len(cand) > max_candidates:
        pos = np.round(np.linspace(0, len(cand) - 1, max_candidates)).astype(int)
        picked = sorted({cand[p] for p in pos} | {cand[0], cand[-1]})
        cand = picked
    return cand


def _prep_gray(frame: np.ndarray, max_side: int):
    import cv2

    if frame.ndim == 3 and frame.shape[2] == 3:
        g = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
    elif frame.ndim == 2:
        g = frame
    else:
        raise ValueError(f"frames: expected [H, W, 3] BGR or [H, W] grey images, got {frame.shape}")
    if g.dtype != np.uint8:
        g = np.clip(g, 0, 255).astype(np.uint8)
    h, w = g.shape
    s = min(1.0, max_side / max(h, w))
    if s < 1.0:
        size = (max(1, int(round(w * s))), max(1, int(round(h * s))))
        g = cv2.resize(g, size, interpolation=cv2.INTER_AREA)
    return g


class _FlowMetric:
    def __init__(self, cfg: FlowFPSConfig):
        import cv2

        self.cfg = cfg
        self.cv2 = cv2
        self.dis = None
        if cfg.method == "dis" and hasattr(cv2, "DISOpticalFlow_create"):
            self.dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_FAST)
        elif cfg.method not in ("dis", "farneback"):
            raise ValueError(f"method must be 'dis' or 'farneback', got {cfg.method!r}")

    def flow(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        if self.dis is not None:
            return self.dis.calc(a, b, None)
        return self.cv2.calcOpticalFlowFarneback(a, b, None, 0.5, 3, 21, 3, 5, 1.2, 0)

    def mag_div(self, a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
        f = self.flow(a, b).astype(np.float64)
        if self.cfg.symmetric:
            f = 0.5 * (f - self.flow(b, a).astype(np.float64))
        h, w = f.shape[:2]
        ch = max(1, int(round(h * self.cfg.crop_ratio)))
        cw = max(1, int(round(w * self.cfg.crop_ratio)))
        y0, x0 = (h - ch) // 2, (w - cw) // 2
        crop = f[y0 : y0 + ch, x0 : x0 + cw]
        mag = float(np.linalg.norm(crop, axis=-1).mean())
        u, v = f[..., 0], f[..., 1]
        du = np.gradient(u, axis=1) if w > 1 else np.zeros_like(u)
        dv = np.gradient(v, axis=0) if h > 1 else np.zeros_like(v)
        div = float(np.std(du + dv))
        return mag, div


def flow_fps(
    frames: str | Path | Sequence[np.ndarray] | np.ndarray | Tensor,
    k: int = NUM_KEYFRAMES,
    *,
    config: FlowFPSConfig | None = None,
    num_frames: int | None = None,
) -> Tensor:
    """Pose-free keyframe selection with an optical-flow distance (the paper's "flow proxy").

    Candidates are every ``stride``-th frame plus the last, thinned to ``max_candidates`` by
    ``round(linspace)``. Frames are converted to grey and resized (long side ≤ 224, INTER_AREA). For
    the flow F from the earlier to the later frame: ``mag`` = mean ‖F‖ over the central crop, ``div`` =
    std over the frame of ``∂u/∂x + ∂v/∂y`` (central differences). Scales ``M``, ``Dv`` = 95th
    percentiles of mag/div from the first candidate to all others (floored at 1e-6; 1.0 with ≤ 1
    candidate); ``d = α·min(mag/M, 1) + (1−α)·min(div/Dv, 1)``, memoised per pair. Greedy FPS as in
    :func:`se3_fps` over the candidates (first and last forced, ties to the lowest index, stop early
    if the best remaining value is not finite). Needs ``opencv-python-headless``.

    Crop placement: ``ch = round(H·crop_ratio)``, top row ``(H − ch) // 2`` (same for width).

    Args:
        frames: a video path (read with OpenCV, frame count from the container), a folder holding
            every frame in name order, or a sequence / array ``[N, H, W, 3]`` of BGR uint8 images
            (``[N, H, W]`` grey also accepted); read by :func:`dyn3d.io.video.read_frames`.
        k: number of keyframes, ``k ≥ 0``.
        config: :class:`FlowFPSConfig` (defaults are the authors').
        num_frames: override of the frame count.

    Returns:
        ascending frame indices ``LongTensor``.

    Example:
        >>> rng = np.random.default_rng(0)
        >>> base = (rng.random((64, 96)) * 255).astype(np.uint8)
        >>> video = [np.roll(base, 2 * i, axis=1) for i in range(12)]
        >>> flow_fps(video, k=3).tolist()[0], flow_fps(video, k=3).tolist()[-1]
        (0, 11)
    """
    cfg = config or FlowFPSConfig()
    k = check_k(k)
    if cfg.stride < 1 or cfg.max_candidates < 2:
        raise ValueError(f"stride must be >= 1 and max_candidates >= 2, got {cfg.stride}, {cfg.max_candidates}")
    n = video_frame_count(frames) if num_frames is None else int(num_frames)
    if n == 0:
        return torch.zeros(0, dtype=torch.long)
    cand = flow_candidates(n, cfg.stride, cfg.max_candidates)
    if k <= 1:
        return torch.tensor([cand[0]], dtype=torch.long)
    if len(cand) <= k:
        return torch.tensor(cand, dtype=torch.long)
    imgs = read_frames(frames, cand, prepare=lambda f: _prep_gray(f, cfg.max_side))
    metric = _FlowMetric(cfg)
    raw: dict[tuple[int, int], tuple[float, float]] = {}

    def mag_div(a: int, b: int) -> tuple[float, float]:
        key = (min(a, b), max(a, b))
        if key not in raw:
            raw[key] = metric.mag_div(imgs[key[0]], imgs[key[1]])
        return raw[key]

    if len(cand) > 1:
        first = [mag_div(cand[0], c) for c in cand[1:]]
        M = max(float(np.percentile([m for m, _ in first], cfg.scale_percentile)), 1e-6)
        Dv = max(float(np.percentile([d for _, d in first], cfg.scale_percentile)), 1e-6)
    else:
        M = Dv = 1.0

    def dist(a: int, b: int) -> float:
        if a == b:
            return 0.0
        m, d = mag_div(a, b)
        return cfg.alpha * min(m / M, 1.0) + (1.0 - cfg.alpha) * min(d / Dv, 1.0)

    if k == 2:
        return torch.tensor([cand[0], cand[-1]], dtype=torch.long)
    c = len(cand)
    min_dist = np.array([min(dist(x, cand[0]), dist(x, cand[-1])) for x in cand], dtype=np.float64)
    min_dist[0] = min_dist[c - 1] = -np.inf
    selected = [0, c - 1]
    while len(selected) < k:
        j = int(np.argmax(min_dist))
        if not np.isfinite(min_dist[j]):
            break
        selected.append(j)
        min_dist = np.minimum(min_dist, [dist(x, cand[j]) for x in cand])
        min_dist[j] = -np.inf
        for s in selected:
            min_dist[s] = -np.inf
    return torch.tensor(sorted(cand[s] for s in selected), dtype=torch.long)


@dataclass(frozen=True)
class FlowSampler:
    """:func:`flow_fps` as a :class:`~dyn3d.geometry.sampling.protocol.FrameSampler` (image-based).

    The poses only give the frame count; the frames themselves must be passed (``frames=``).
    :meth:`candidates` is :func:`flow_candidates` with this sampler's config.

    Example:
        >>> FlowSampler().candidates(5)
        [0, 1, 2, 3, 4]
    """

    config: FlowFPSConfig = FlowFPSConfig()
    name: str = "flow"

    def __call__(self, c2w: Tensor | None, k: int, *, frames: Any = None) -> list[int]:
        if frames is None:
            raise ValueError("FlowSampler needs the video frames (frames=a video path, a frame folder or images)")
        n = None if c2w is None else len(c2w)
        return [int(i) for i in flow_fps(frames, k, config=self.config, num_frames=n).tolist()]

    def candidates(self, n: int) -> list[int]:
        """The frames :meth:`__call__` reads in a video of ``n`` frames."""
        return flow_candidates(int(n), self.config.stride, self.config.max_candidates)
