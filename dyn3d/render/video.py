"""Render camera trajectories of a :class:`~dyn3d.render.scene.GaussianScene` to uint8 frames / mp4."""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from dyn3d.spec import VIDEO_FPS

__all__ = ["frames_to_uint8", "render_video", "available_memory_bytes"]


def frames_to_uint8(images: Tensor) -> np.ndarray:
    """``[..., H, W, 3]`` float images → uint8 (clamp to [0, 1], round half up ×255).

    Example:
        >>> import torch
        >>> frames_to_uint8(torch.tensor([[[[0.0, 0.5, 1.2]]]]))
        array([[[[  0, 128, 255]]]], dtype=uint8)
    """
    x = images.detach().clamp(0.0, 1.0).mul(255.0).add(0.5).floor()
    return x.to(torch.uint8).cpu().numpy()


def available_memory_bytes() -> int | None:
    """Bytes of RAM free now (Linux ``sysconf``; None where the platform does not say)."""
    try:
        return int(os.sysconf("SC_PAGE_SIZE")) * int(os.sysconf("SC_AVPHYS_PAGES"))
    except (AttributeError, OSError, ValueError):
        return None


def _check_size(width: int, height: int) -> None:
    for name, v in (("width", width), ("height", height)):
        if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < 1:
            raise ValueError(f"render_video: {name} = {v!r}: expected a positive integer of pixels")


def render_video(
    scene: Any,
    c2w: Tensor,
    K: Tensor,
    width: int,
    height: int,
    path: str | os.PathLike | None = None,
    *,
    frame_indices: Sequence[int] | None = None,
    fps: float = VIDEO_FPS,
    batch_size: int = 1,
    progress: bool = True,
    return_frames: bool = True,
    on_frame: Callable[[int, np.ndarray], None] | None = None,
    max_bytes: int | None = None,
    **options: Any,
) -> np.ndarray | None:
    """Render the frames of a metric-world trajectory, streaming each batch to its consumers.

    Frames go to the mp4 writer and ``on_frame`` as they are rendered; only ``return_frames``
    keeps them all. That array (``F × H × W × 3`` bytes) is checked against ``max_bytes``
    (default: the RAM free now) **before** anything is rendered: a long path at a high resolution
    is refused up front, naming the frames, the resolution and the bytes, instead of failing after
    an hour (a 4K path of 4,000 frames would need ~100 GiB). Stream it with ``return_frames=False``.

    Args:
        scene: a :class:`~dyn3d.render.scene.GaussianScene` (anything with its ``render``).
        c2w: ``[N, 4, 4]`` camera-to-world poses, OpenCV axes, metric world.
        K: ``[3, 3]`` or ``[N, 3, 3]`` intrinsics in pixels.
        path: optional ``.mp4`` written with OpenCV (mp4v), frame by frame as they are rendered.
        frame_indices: only these frames are rendered (in this order); default all.
        batch_size: cameras per :meth:`render` call.
        progress: show a tqdm bar.
        return_frames: keep and return every frame (default); ``False`` streams only.
        on_frame: called with ``(frame index, [H, W, 3] uint8)`` for each frame, in order.
        max_bytes: largest frame array ``return_frames`` may hold (default: free RAM).
        **options: passed to ``scene.render`` (render_mode is forced to ``"RGB"``).

    Returns:
        ``[F, H, W, 3]`` uint8 frames (F = number of selected frames), or None without
        ``return_frames``.

    Raises:
        ValueError: bad shapes or indices, a non-positive size, frames that cannot be held, or a
            video writer OpenCV cannot open (naming the path and the resolution).

    Example:
        >>> class Flat:  # a stand-in scene: every pixel grey
        ...     def render(self, viewmats, K, w, h, **kw):
        ...         return torch.full((len(viewmats), h, w, 3), 0.5), None, None
        >>> c2w = torch.eye(4).expand(3, 4, 4)
        >>> render_video(Flat(), c2w, torch.eye(3), 4, 2, progress=False).shape
        (3, 2, 4, 3)
        >>> render_video(Flat(), c2w, torch.eye(3), 4000, 3000, progress=False, max_bytes=10**8)
        Traceback (most recent call last):
        ...
        ValueError: render_video: 3 frames at 4000x3000 would hold 0.10 GiB in memory (limit 0.09 GiB)...

    """
    from tqdm.auto import tqdm

    if c2w.dim() != 3 or c2w.shape[1:] != (4, 4):
        raise ValueError(f"c2w: expected [N, 4, 4], got {tuple(c2w.shape)}")
    _check_size(width, height)
    n = c2w.shape[0]
    idx = list(range(n)) if frame_indices is None else [int(i) for i in frame_indices]
    bad = [i for i in idx if not 0 <= i < n]
    if bad:
        raise ValueError(f"frame_indices out of range [0, {n}): {bad[:5]}")
    if K.dim() == 2:
        K = K[None].expand(n, 3, 3)
    if K.shape != (n, 3, 3):
        raise ValueError(f"K: expected [3, 3] or [{n}, 3, 3], got {tuple(K.shape)}")
    frames = None
    if return_frames:
        need = len(idx) * height * width * 3
        limit = available_memory_bytes() if max_bytes is None else int(max_bytes)
        if limit is not None and need > limit:
            raise ValueError(
                f"render_video: {len(idx)} frames at {width}x{height} would hold {need / 2**30:.2f} GiB "
                f"in memory (limit {limit / 2**30:.2f} GiB); stream them to the video instead "
                "(return_frames=False; `dyn3d scene render` does), or render fewer frames"
            )
        frames = np.empty((len(idx), height, width, 3), np.uint8)
    options = {**options, "render_mode": "RGB"}
    writer = None
    if path is not None:
        import cv2

        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), float(fps), (width, height))
        if not writer.isOpened():
            raise ValueError(
                f"{path}: OpenCV could not open an mp4 (mp4v) writer for {width}x{height} at {fps:g} fps "
                "(a resolution or frame rate the codec refuses, or a path it cannot write)"
            )
    step = max(1, batch_size)
    try:
        with torch.no_grad(), tqdm(total=len(idx), desc="render", unit="frame", disable=not progress) as bar:
            for b0 in range(0, len(idx), step):
                sel = idx[b0 : b0 + step]
                poses = c2w[sel].to(torch.float64)
                viewmats = torch.linalg.inv(poses)
                img, _, _ = scene.render(viewmats, K[sel], width, height, **options)
                out = frames_to_uint8(img[..., :3])
                if frames is not None:
                    frames[b0 : b0 + len(sel)] = out
                for i, f in zip(sel, out):
                    if writer is not None:
                        writer.write(np.ascontiguousarray(f[..., ::-1]))
                    if on_frame is not None:
                        on_frame(i, f)
                bar.update(len(sel))
    finally:
        if writer is not None:
            writer.release()
    return frames
