"""Render camera trajectories of a :class:`~dyn3d.render.scene.GaussianScene` to uint8 frames / mp4."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

__all__ = ["frames_to_uint8", "render_video"]


def frames_to_uint8(images: Tensor) -> np.ndarray:
    """``[..., H, W, 3]`` float images → uint8 (clamp to [0, 1], round half up ×255).

    Example:
        >>> import torch
        >>> frames_to_uint8(torch.tensor([[[[0.0, 0.5, 1.2]]]]))
        array([[[[  0, 128, 255]]]], dtype=uint8)
    """
    x = images.detach().clamp(0.0, 1.0).mul(255.0).add(0.5).floor()
    return x.to(torch.uint8).cpu().numpy()


def render_video(
    scene: Any,
    c2w: Tensor,
    K: Tensor,
    width: int,
    height: int,
    path: str | os.PathLike | None = None,
    *,
    frame_indices: Sequence[int] | None = None,
    fps: float = 30.0,
    batch_size: int = 1,
    progress: bool = True,
    **options: Any,
) -> np.ndarray:
    """Render the frames of a metric-world trajectory.

    Args:
        scene: a :class:`~dyn3d.render.scene.GaussianScene` (anything with its ``render``).
        c2w: ``[N, 4, 4]`` camera-to-world poses, OpenCV axes, metric world.
        K: ``[3, 3]`` or ``[N, 3, 3]`` intrinsics in pixels.
        path: optional ``.mp4`` written with OpenCV (mp4v), frame by frame as they are rendered.
        frame_indices: only these frames are rendered (in this order); default all.
        batch_size: cameras per :meth:`render` call.
        progress: show a tqdm bar.
        **options: passed to ``scene.render`` (render_mode is forced to ``"RGB"``).

    Returns:
        ``[F, H, W, 3]`` uint8 frames (F = number of selected frames).
    """
    from tqdm.auto import tqdm

    if c2w.dim() != 3 or c2w.shape[1:] != (4, 4):
        raise ValueError(f"c2w: expected [N, 4, 4], got {tuple(c2w.shape)}")
    n = c2w.shape[0]
    idx = list(range(n)) if frame_indices is None else [int(i) for i in frame_indices]
    bad = [i for i in idx if not 0 <= i < n]
    if bad:
        raise ValueError(f"frame_indices out of range [0, {n}): {bad[:5]}")
    if K.dim() == 2:
        K = K[None].expand(n, 3, 3)
    if K.shape != (n, 3, 3):
        raise ValueError(f"K: expected [3, 3] or [{n}, 3, 3], got {tuple(K.shape)}")
    options = {**options, "render_mode": "RGB"}
    writer = None
    if path is not None:
        import cv2

        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), float(fps), (width, height))
        if not writer.isOpened():
            raise ValueError(f"{path}: OpenCV could not open an mp4 writer")
    frames = np.empty((len(idx), height, width, 3), np.uint8)
    try:
        with torch.no_grad(), tqdm(total=len(idx), desc="render", unit="frame", disable=not progress) as bar:
            for b0 in range(0, len(idx), max(1, batch_size)):
                sel = idx[b0 : b0 + max(1, batch_size)]
                poses = c2w[sel].to(torch.float64)
                viewmats = torch.linalg.inv(poses)
                img, _, _ = scene.render(viewmats, K[sel], width, height, **options)
                out = frames_to_uint8(img[..., :3])
                frames[b0 : b0 + len(sel)] = out
                if writer is not None:
                    for f in out:
                        writer.write(np.ascontiguousarray(f[..., ::-1]))
                bar.update(len(sel))
    finally:
        if writer is not None:
            writer.release()
    return frames
